"""The reference mapper executive's HDF5 telemetry, written with the real writer (h5py),
for fixtures: one group per source and one resizable, chunked dataset per variable,
appended one row per packet the way the reference's DataRouter does. Not used by the
tests themselves (CI has no h5py); the files it writes are committed under tests/fixtures/.

usage:
  hotspot_log.py RUNDIR GEOMETRY_CSV OUTDIR [--split K]
      from a run directory's dwells.csv (the mapper clock's chop starts), writes
      OUTDIR/profile.csv (the plan the executive ran, as hotspot's planner writes it) and the telemetry of that
      sequence as OUTDIR/hotspot_<local time>.hdf5, a new file after dwell K (--split)
  hotspot_log.py old OUTDIR
      a log in the schema from before the 2022 driver change (`Time UTC (s)`,
      `Motor Delta Angle Command (rad)`, a `LabJack Cmd` group)

The executive logs, per move, one `algorithm` row per <= 5 mm segment (time, position
command, motor angle command in the order sw, nw, se, ne) and one at homing, then one
`Hawkeye Cmd` row (time, emitter byte) just before each flash train; the train itself
(1 ms settle, then 0.1 s half-periods starting OFF: 21 edges, 2.0 s) is not logged, so
the Hawkeye time is written 0.101 s before the dwell's first ON edge.
"""
import csv
import datetime
import math
import os
import sys

import h5py
import numpy as np

PITCH, MINOR_DIAMETER = 1.5e-3, 30.14e-3
SEGMENT = 0.005
FIRST_ON_AFTER_COMMAND = 0.101


def eyelets(geometry_csv):
    with open(geometry_csv) as f:
        row = next(csv.DictReader(f))
    g = {k: float(v) for k, v in row.items() if k in ("sw_0", "sw_1", "nw_0", "nw_1", "se_0", "se_1", "ne_0", "ne_1", "w", "h")}
    return g


def motor_angles(g, x, y):
    """Drum angles (rad) in the log's order sw, nw, se, ne: cable length over the helix turn length."""
    turn = math.hypot(PITCH, math.pi * MINOR_DIAMETER)
    w, h = g["w"] / 2, g["h"] / 2
    corners = {"sw": (-w, -h), "nw": (-w, h), "se": (w, -h), "ne": (w, h)}
    out = []
    for name in ("sw", "nw", "se", "ne"):
        dx, dy = corners[name]
        length = math.hypot(x + dx - g[name + "_0"], y + dy - g[name + "_1"])
        out.append(2 * math.pi * length / turn)
    return out


class DataRouter:
    """Appends rows to resizable datasets, one group per source, as the reference does."""

    def __init__(self, path):
        self.file = h5py.File(path, "w")

    def append(self, group, name, value):
        value = np.asarray(value, dtype="f8")
        g = self.file.require_group(group)
        if name not in g:
            g.create_dataset(name, shape=(0,) + value.shape, maxshape=(None,) + value.shape, chunks=(64,) + value.shape, dtype="f8")
        d = g[name]
        d.resize(d.shape[0] + 1, axis=0)
        d[-1] = value

    def close(self):
        self.file.close()


def local_name(t):
    return "hotspot_%s.hdf5" % datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%Y-%m-%d_%H-%M-%S")


def main(run, geometry_csv, out, split):
    g = eyelets(geometry_csv)
    with open(os.path.join(run, "dwells.csv")) as f:
        dwells = list(csv.DictReader(f))
    os.makedirs(out, exist_ok=True)
    # The profile as hotspot's planner writes it: the reference's three columns first (all
    # the executive reads), then the point id, role and grid indices.
    with open(os.path.join(out, "profile.csv"), "w") as f:
        f.write("flasher_cmds,pos_cmd_0s,pos_cmd_1s,point_id,role,row,col\n")
        for d in dwells:
            f.write("%s,%s,%s,%s,%s,%s,%s\n" % (d["sources"], d["x_m"], d["y_m"], d["point_id"], d["role"], d["row"], d["col"]))
    commands = [float(d["t_start"]) - FIRST_ON_AFTER_COMMAND for d in dwells]
    router = DataRouter(os.path.join(out, local_name(commands[0] - 5.0)))
    # Homing ends parked at the first point's neighbourhood: the centre of the scan.
    xs, ys = [float(d["x_m"]) for d in dwells], [float(d["y_m"]) for d in dwells]
    here = (sum(xs) / len(xs), sum(ys) / len(ys))
    t_home = commands[0] - 5.0
    router.append("algorithm", "Local Time (s)", t_home)
    router.append("algorithm", "Position Command (m)", here)
    router.append("algorithm", "Motor Angle Command (rad)", motor_angles(g, *here))
    for k, (d, t_command) in enumerate(zip(dwells, commands)):
        if split is not None and k == split:
            router.close()
            router = DataRouter(os.path.join(out, local_name(t_command - 1.0)))
        target = (float(d["x_m"]), float(d["y_m"]))
        distance = math.hypot(target[0] - here[0], target[1] - here[1])
        segments = max(1, math.ceil(distance / SEGMENT - 1e-9)) if distance > 0 else 0
        for s in range(1, segments + 1):
            f = s / segments
            p = target if s == segments else (here[0] + f * (target[0] - here[0]), here[1] + f * (target[1] - here[1]))
            t = t_command - 1.0 + 0.8 * s / segments
            router.append("algorithm", "Local Time (s)", t)
            router.append("algorithm", "Position Command (m)", p)
            router.append("algorithm", "Motor Angle Command (rad)", motor_angles(g, *p))
        here = target
        router.append("Hawkeye Cmd", "Local Time (s)", t_command)
        router.append("Hawkeye Cmd", "Hawkeye Cmd Byte", float(d["sources"]))
    router.close()


def old(out):
    os.makedirs(out, exist_ok=True)
    router = DataRouter(os.path.join(out, "hotspot_2021-11-02_10-00-00.hdf5"))
    for k in range(3):
        router.append("algorithm", "Time UTC (s)", 1635847200.0 + k)
        router.append("algorithm", "Position Command (m)", (0.3, 0.25))
        router.append("algorithm", "Motor Delta Angle Command (rad)", (0.1, 0.0, -0.1, 0.0))
        router.append("LabJack Cmd", "Time UTC (s)", 1635847200.5 + k)
        router.append("LabJack Cmd", "LabJack Cmd Byte", 7.0)
    router.close()


if __name__ == "__main__":
    if sys.argv[1:2] == ["old"]:
        old(sys.argv[2])
    else:
        args = sys.argv[1:]
        split = int(args[args.index("--split") + 1]) if "--split" in args else None
        main(args[0], args[1], args[2], split)
