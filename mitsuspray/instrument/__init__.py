"""What the camera does to light: sensor counts and noise (:mod:`.sensor`) and camera frames
on disk (:mod:`.frames`: writing TIFF stacks, reading frame sets and backgrounds)."""
