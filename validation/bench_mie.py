"""Benchmark of mitsuspray.optics.mie against Python-accessible Mie codes (one run, one machine).

Cases:
  (a) phase table: 500 diameters log-spaced 1-100 um (x = pi d / 650 nm, 4.8-483) x 1801
      angles 0-180 deg, m = 1.39;
  (b) one particle x = 483, 1801 angles, m = 1.39;
  (c) efficiencies (qext, qsca, qback, g) for 1e5 sizes (diameters 1-100 um, m = 1.39).
Peers: miepython (numba backend MIEPYTHON_USE_JIT=1, and the pure-NumPy one =0), PyMieScatt
(needs ``scipy.integrate.trapz``, removed in SciPy 1.14: this benchmark adds the alias
``trapz = trapezoid`` inside its own worker process only), scattnlay (double precision).

Every code runs in its own subprocess (environment set before import), after a warm-up
(numba compilation is not timed); the time is the minimum over repeats, and for the fast
codes (mitsuspray, miepython-numba) also over interleaved rounds, because the machine is
shared with other jobs.  Peers whose
estimated time exceeds the budget are timed on an evenly spread subset of sizes and
extrapolated in proportion to the summed series length (marked "extrapolated").  Errors are
the largest relative errors against the 50-digit mpmath reference at the sample points of
validation/data/bench_reference.json (validation/mie_reference.py --bench): |S1|^2 and
|S2|^2 for (a) and (b), qext, qsca and g for (c).

Usage: python validation/bench_mie.py [--repeats 3] [--budget 60] [--out validation/results/bench_mie.md]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
REF_PATH = HERE / "data" / "bench_reference.json"
sys.path.insert(0, str(HERE))
from mie_reference import bench_grid_a, bench_grid_c  # noqa: E402

M = 1.39
XB = 483.0

PEERS = ["mitsuspray", "mitsuspray-1thread", "miepython-numba", "miepython-numpy", "scattnlay", "PyMieScatt"]


# ------------------------------------------------------------------------ adapters
class Adapter:
    name = ""

    def setup(self):
        pass

    def table(self, x, mu):
        """(S1, S2) arrays (len(x), len(mu)), Bohren & Huffman normalisation."""
        raise NotImplementedError

    def effs(self, x):
        """(qext, qsca, qback, g) arrays."""
        raise NotImplementedError

    def version(self) -> str:
        return ""


class MitsusprayAdapter(Adapter):
    def __init__(self, threads):
        self.threads = threads

    def setup(self):
        sys.path.insert(0, str(ROOT))
        from mitsuspray.optics import mie

        self.mie = mie

    def table(self, x, mu):
        return self.mie.amplitudes(M, x, mu, threads=self.threads)

    def effs(self, x):
        e = self.mie.efficiencies(M, x, threads=self.threads)
        return e.qext, e.qsca, e.qback, e.g

    def version(self):
        from mitsuspray import __version__

        return f"mitsuspray {__version__}, {self.threads or 'all'} thread(s)"


class MiepythonAdapter(Adapter):
    def __init__(self, jit):
        self.jit = jit

    def setup(self):
        import miepython

        self.mp = miepython

    def table(self, x, mu):
        s1 = np.empty((len(x), len(mu)), complex)
        s2 = np.empty_like(s1)
        for i, xi in enumerate(x):
            a, b = self.mp.S1_S2(M, float(xi), mu, norm="wiscombe")  # wiscombe = B&H norm
            s1[i], s2[i] = a, b
        return s1, s2

    def effs(self, x):
        r = self.mp.efficiencies_mx(M, np.asarray(x))
        return r[0], r[1], r[2], r[3]

    def version(self):
        return f"miepython {self.mp.__version__} (MIEPYTHON_USE_JIT={self.jit})"


class ScattnlayAdapter(Adapter):
    def setup(self):
        from scattnlay import scattnlay

        self.f = scattnlay

    def table(self, x, mu):
        theta = np.arccos(np.clip(mu, -1, 1))
        xs = np.asarray(x, float)[:, None]
        ms = np.full(xs.shape, complex(M))
        r = self.f(xs, ms, theta)
        return np.atleast_2d(r[8]), np.atleast_2d(r[9])

    def effs(self, x):
        xs = np.asarray(x, float)[:, None]
        r = self.f(xs, np.full(xs.shape, complex(M)))
        qext, qsca, qbk, g = r[1], r[2], r[4], r[6]
        # scattnlay's Qbk is 4 pi dC/dOmega(180)/(pi a^2) = B&H Q_back
        return qext, qsca, qbk, g

    def version(self):
        try:
            from importlib.metadata import version

            return f"scattnlay {version('scattnlay')} (double precision)"
        except Exception:
            return "scattnlay"


class PyMieScattAdapter(Adapter):
    def setup(self):
        import scipy.integrate as si

        self.shim = False
        if not hasattr(si, "trapz"):  # removed in SciPy 1.14; PyMieScatt 1.8 imports it
            si.trapz = si.trapezoid
            self.shim = True
        import PyMieScatt

        self.ps = PyMieScatt

    def table(self, x, mu):
        s1 = np.empty((len(x), len(mu)), complex)
        s2 = np.empty_like(s1)
        for i, xi in enumerate(x):
            for j, u in enumerate(mu):
                s1[i, j], s2[i, j] = self.ps.MieS1S2(M, float(xi), float(u))
        return s1, s2

    def effs(self, x):
        out = np.empty((4, len(x)))
        lam = 650.0
        for i, xi in enumerate(x):
            r = self.ps.MieQ(M, lam, float(xi) * lam / np.pi)
            out[:, i] = r[0], r[1], r[5], r[3]
        return out[0], out[1], out[2], out[3]

    def version(self):
        v = getattr(self.ps, "__version__", "1.8")
        return f"PyMieScatt {v}" + (" (scipy.integrate.trapz shim)" if self.shim else "")


def make_adapter(name):
    if name == "mitsuspray":
        return MitsusprayAdapter(0)
    if name == "mitsuspray-1thread":
        return MitsusprayAdapter(1)
    if name == "miepython-numba":
        return MiepythonAdapter(1)
    if name == "miepython-numpy":
        return MiepythonAdapter(0)
    if name == "scattnlay":
        return ScattnlayAdapter()
    if name == "PyMieScatt":
        return PyMieScattAdapter()
    raise ValueError(name)


# -------------------------------------------------------------------------- worker
def wiscombe_len(x):
    x = np.asarray(x, float)
    return x + 4.05 * np.cbrt(x) + 2


def rel_err(a, b):
    return float(np.max(np.abs(np.asarray(a) / np.asarray(b) - 1.0)))


def s_errors(s1, s2, rows, idx_mu):
    e = 0.0
    for k, row in enumerate(rows):
        r1 = np.abs(np.array([complex(*v) for v in row["s1"]])) ** 2
        r2 = np.abs(np.array([complex(*v) for v in row["s2"]])) ** 2
        e = max(e, rel_err(np.abs(s1[k][idx_mu]) ** 2, r1), rel_err(np.abs(s2[k][idx_mu]) ** 2, r2))
    return e


def timed(fn, repeats):
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def worker(name: str, case: str, repeats: int, budget: float) -> dict:
    if name == "miepython-numba":
        os.environ["MIEPYTHON_USE_JIT"] = "1"
    elif name == "miepython-numpy":
        os.environ["MIEPYTHON_USE_JIT"] = "0"
    ad = make_adapter(name)
    try:
        ad.setup()
    except Exception as exc:  # report honestly, e.g. PyMieScatt with new SciPy
        return {"peer": name, "case": case, "error": f"{type(exc).__name__}: {exc}"}
    ref = json.loads(REF_PATH.read_text())["cases"]
    res = {"peer": name, "case": case, "version": ad.version()}
    xa, mu_a = bench_grid_a()
    if case in ("a", "b"):
        if case == "a":
            x, mu, spec = xa, mu_a, ref["a"]
            ref_x_idx = spec["idx_x"]
        else:
            x, mu, spec = np.array([XB]), mu_a, ref["b"]
            ref_x_idx = [0]
        idx_mu = spec["idx_mu"]
        ad.table(x[:2], mu[:5])  # warm-up (numba compilation)
        # estimate from a spread subset
        sub = np.unique(np.linspace(0, len(x) - 1, min(len(x), 10)).astype(int))
        t_sub, _ = timed(lambda: ad.table(x[sub], mu), 1)
        est = t_sub * wiscombe_len(x).sum() / wiscombe_len(x[sub]).sum()
        if est <= budget or len(x) == 1:
            reps = repeats if est * repeats <= budget else 1
            t, (s1, s2) = timed(lambda: ad.table(x, mu), reps)
            res.update(time_s=t, repeats=reps, extrapolated=False)
            res["err_s"] = s_errors(s1[ref_x_idx], s2[ref_x_idx], spec["rows"], idx_mu)
        else:
            res.update(time_s=est, repeats=1, extrapolated=True,
                       note=f"timed on {len(sub)} of {len(x)} sizes, scaled by summed series length")
            s1, s2 = ad.table(x[ref_x_idx], mu[idx_mu])
            res["err_s"] = s_errors(s1, s2, spec["rows"], np.arange(len(idx_mu)))
    else:
        x = bench_grid_c()
        spec = ref["c"]
        ad.effs(x[:3])
        sub = np.arange(0, len(x), 1000)
        t_sub, _ = timed(lambda: ad.effs(x[sub]), 1)
        est = t_sub * wiscombe_len(x).sum() / wiscombe_len(x[sub]).sum()
        idx = spec["idx_x"]
        if est <= budget:
            reps = repeats if est * repeats <= budget else 1
            t, q = timed(lambda: ad.effs(x), reps)
            res.update(time_s=t, repeats=reps, extrapolated=False)
            q = [np.asarray(v)[idx] for v in q]
        else:
            res.update(time_s=est, repeats=1, extrapolated=True,
                       note=f"timed on {len(sub)} of {len(x)} sizes, scaled by summed series length")
            q = ad.effs(x[idx])
        rows = spec["rows"]
        res["err_q"] = max(rel_err(q[0], [r["qext"] for r in rows]), rel_err(q[1], [r["qsca"] for r in rows]),
                           rel_err(q[3], [r["g"] for r in rows]))
        res["err_qback"] = rel_err(q[2], [r["qback"] for r in rows])
    return res


# -------------------------------------------------------------------------- driver
def run_worker(name, case, repeats, budget, timeout):
    cmd = [sys.executable, __file__, "--worker", name, "--case", case, "--repeats", str(repeats),
           "--budget", str(budget)]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"peer": name, "case": case, "error": f"timed out after {timeout} s"}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        tail = (p.stderr or p.stdout).strip().splitlines()[-1:] or ["no output"]
        return {"peer": name, "case": case, "error": f"exit {p.returncode}: {tail[0][:200]}"}
    return json.loads(lines[-1])


def fmt_t(t):
    return f"{t:.3g}"


def markdown(results, args) -> str:
    cases = {"a": "(a) 500 sizes x 1801 angles", "b": "(b) x = 483, 1801 angles", "c": "(c) efficiencies, 1e5 sizes"}
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except Exception:
        cpu = platform.processor()
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",)
    out = ["# Mie benchmark (validation/bench_mie.py)", "",
           f"Machine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}; 1-min load average "
           f"{getattr(args, 'load_start', float('nan')):.2f} at the start and {load[0]:.2f} at the end (the "
           f"machine is shared with other jobs; times are minima over {args.repeats} repeats where affordable "
           f"and, for the fast codes, over {args.rounds} interleaved rounds). "
           f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
           "", "m = 1.39, wavelength 650 nm. Errors: largest relative error against the 50-digit mpmath reference "
           "(validation/mie_reference.py --bench) at its sample points: |S1|^2 and |S2|^2 for (a), (b) "
           "(5 sizes x 91 angles, 181 angles); qext, qsca, g for (c) (41 sizes). "
           "Ratio = time / fastest peer's time (peers exclude mitsuspray).", ""]
    versions = {}
    for case in "abc":
        rows = [r for r in results if r["case"] == case]
        peers = [r for r in rows if "time_s" in r and not r["peer"].startswith("mitsuspray")]
        fastest = min((r["time_s"] for r in peers), default=None)
        out += [f"## {cases[case]}", "", "| code | time (s) | ratio to fastest peer | max rel. error | note |",
                "|---|---:|---:|---:|---|"]
        for r in rows:
            if "version" in r:
                versions[r["peer"]] = r["version"]
            if "error" in r:
                out.append(f"| {r['peer']} | - | - | - | failed: {r['error']} |")
                continue
            err = r.get("err_s", r.get("err_q"))
            ratio = f"{r['time_s'] / fastest:.3g}" if fastest else "-"
            note = r.get("note", "") if r.get("extrapolated") else (
                f"min of {r['repeats']} x {r['rounds']} interleaved rounds" if "rounds" in r else f"min of {r['repeats']}")
            if case == "c":
                note += f"; qback error {r['err_qback']:.1e}"
            out.append(f"| {r['peer']} | {fmt_t(r['time_s'])} | {ratio} | {err:.1e} | {note} |")
        ms = next((r for r in rows if r["peer"] == "mitsuspray" and "time_s" in r), None)
        if ms and fastest:
            fp = min(peers, key=lambda r: r["time_s"])
            out += ["", f"mitsuspray (all cores) is **{fastest / ms['time_s']:.1f}x** faster than the fastest peer "
                    f"({fp['peer']}), with max error {ms.get('err_s', ms.get('err_q')):.1e} vs "
                    f"{fp.get('err_s', fp.get('err_q')):.1e}."]
        out.append("")
    out += ["## Versions", ""] + [f"- {k}: {v}" for k, v in versions.items()] + [""]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker")
    ap.add_argument("--case", default="a")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds for the fast codes")
    ap.add_argument("--budget", type=float, default=60.0, help="seconds per peer and case before extrapolating")
    ap.add_argument("--timeout", type=float, default=900.0)
    ap.add_argument("--peers", default=",".join(PEERS))
    ap.add_argument("--cases", default="abc")
    ap.add_argument("--out", default=str(HERE / "results" / "bench_mie.md"))
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker, args.case, args.repeats, args.budget)))
        return 0
    args.load_start = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    # The machine is shared: the fast codes are run in interleaved rounds (each round runs
    # every fast code once per case) and the best round is kept, so that a load spike does
    # not bias one code against another.  Slow peers run once.
    peers = args.peers.split(",")
    fast = [p for p in peers if p in ("mitsuspray", "mitsuspray-1thread", "miepython-numba")]
    best = {}
    for rnd in range(args.rounds):
        for case in args.cases:
            for name in fast:
                r = run_worker(name, case, args.repeats, args.budget, args.timeout)
                r["rounds"] = rnd + 1
                print(json.dumps(r), file=sys.stderr, flush=True)
                key = (name, case)
                if key not in best or r.get("time_s", float("inf")) < best[key].get("time_s", float("inf")):
                    best[key] = r
                best[key]["rounds"] = rnd + 1
    results = []
    for case in args.cases:
        for name in peers:
            if (name, case) in best:
                results.append(best[(name, case)])
            else:
                r = run_worker(name, case, args.repeats, args.budget, args.timeout)
                print(json.dumps(r), file=sys.stderr, flush=True)
                results.append(r)
    text = markdown(results, args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, out)
    (out.with_suffix(".json")).write_text(json.dumps(results, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
