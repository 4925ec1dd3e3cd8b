"""The paper's plane-parallel check, computed with POPPY (an independent implementation):
a unit plane wave at 922 um through a 10 cm diameter circular aperture, 50 cm downstream.
Writes the intensity along the x axis through the centre, relative to the incident
intensity, to tests/data/poppy_aperture_922um_50cm.csv.

Run: pip install poppy==1.1.2 && python3 tests/independent/poppy_fresnel_aperture.py
(not part of CI: the CSV it wrote is committed and read by tests/optics.rs)."""

import csv
import os
import pathlib

import astropy.units as u
import numpy as np
import poppy

NPIX, OVERSAMPLE = int(os.environ.get("NPIX", 256)), int(os.environ.get("OVERSAMPLE", 16))
wf = poppy.FresnelWavefront(beam_radius=0.05 * u.m, wavelength=922e-6 * u.m, npix=NPIX, oversample=OVERSAMPLE)
wf *= poppy.CircularAperture(radius=0.05 * u.m)
incident = wf.intensity.max()
wf.propagate_fresnel(0.5 * u.m)
intensity = wf.intensity / incident
pitch = wf.pixelscale.to(u.m / u.pixel).value
centre = intensity.shape[0] // 2
rows = []
for ix in range(intensity.shape[1]):
    x = (ix - centre) * pitch
    if abs(x) <= 0.07 + 1e-12:
        rows.append((x, intensity[centre, ix]))
out = pathlib.Path(__file__).resolve().parents[1] / "data" / "poppy_aperture_922um_50cm.csv"
with open(out, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["x_m", "intensity"])
    for x, v in rows:
        w.writerow([repr(float(x)), repr(float(v))])
print(f"{out}: {len(rows)} points, pitch {pitch:.3e} m, peak {intensity.max():.4f}, poppy {poppy.__version__}")
