"""mitsuspray._lazy under threads: a stand-in used while another thread is still importing its
module waits for that import, as an import statement does (the OpenFOAM reader parses field
files in threads, and one read pyarrow.csv half-initialised: "partially initialized module
'pyarrow.csv' has no attribute 'read_csv'", in 3 of 6 runs of tests/io)."""

from __future__ import annotations

import sys
import threading
import time

from mitsuspray import _lazy


def test_a_stand_in_waits_for_an_import_in_progress_in_another_thread(tmp_path, monkeypatch):
    name = f"slow_module_{time.monotonic_ns()}"
    (tmp_path / f"{name}.py").write_text("import time\ntime.sleep(0.5)\nvalue = 42\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    lazy = _lazy.load(name)
    importer = threading.Thread(target=__import__, args=(name,))
    importer.start()
    t0 = time.monotonic()
    while name not in sys.modules:  # the other thread has begun: the module is half-initialised
        assert time.monotonic() - t0 < 10
        time.sleep(0.001)
    assert lazy.value == 42
    importer.join()
    sys.modules.pop(name, None)
