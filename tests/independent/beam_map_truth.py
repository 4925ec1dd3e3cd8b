"""Independent generator of a beam-map measurement with known truth (standard library
only; shares nothing with hotspot but the file contracts of docs/formats.md and the MCE
flat-file layout of mce_tool.py).

usage:
  beam_map_truth.py FIXTURE_RUNFILE OUTDIR [--snr S] [--seed N] [--side N] [--tie-first] [--no-drops]
                    [--netcdf DIR [--drop-record K] [--records-per-file N]]

writes into OUTDIR:
  run/dwells.csv, run/chop_edges.csv   a 9 x 9 snake with a tie point after every row
  mce0.dat, mce0.dat.run               one readout card, 4 x 8 detectors, 100 Hz, mode 2
  channels.csv                         2 feeds x 2 pols x 7 spectral channels + 4 bad ones
  truth.csv                            the true beams (predicted-beam table)
  truth.txt                            clock offset and the bad channels, key=value

--side N makes the snake N x N (default 9); --tie-first visits the tie point first too, as
the reference's tie-point profiles do; --no-drops writes every frame (the length is
then a whole number of seconds). --netcdf DIR also writes the same measurement as TIME's
netCDF archive (needs the netCDF4 package; see time_netcdf.py), where --drop-record K
leaves record K as the writer's all-zero fallback and the flat file without those frames.

The detectors see: each dwell's 5 Hz chop (the first source, at the raft centre) through
the feed's elliptical Gaussian beam, integrated over each 10 ms sample and lagged by a
one-pole detector response; a per-channel responsivity; a 20 % linear gain drift over the
run; white noise with a 1/f component per channel and a common random-walk drift;
100-sigma single-sample spikes at 1e-4; frames dropped at random plus one burst of 20;
two dead channels, a noisy one and a flux-jumping one; the mapper clock 0.37 s behind the
detector clock.
"""
import math
import os
import random
import struct
import sys

from mce_tool import frame_words

RATE = 100.0  # Hz: 50 MHz / (num_rows 4 x row_len 100 x data_rate 1250)
ROWS, COLS = 4, 8
CTIME = 1780000000  # detector clock at the first frame
CLOCK_OFFSET = 0.37  # detector - mapper (s)
TAU = 0.008  # detector time constant (s)
CHOP_HZ, FLASHES, DUTY = 5.0, 10, 0.5
SIDE, STEP = 9, 0.014
CENTRE = (0.30, 0.25)
DRIFT = 0.20
SPIKE_RATE, SPIKE_SIGMA = 1e-4, 100.0
DROP_RATE = 0.005
# feed, pol, x0, y0, fwhm_major, fwhm_minor, theta
BEAMS = [
    (0, 0, 0.3031, 0.2472, 0.050, 0.042, 0.5),
    (0, 1, 0.3012, 0.2493, 0.048, 0.044, 0.3),
    (1, 0, 0.2926, 0.2561, 0.052, 0.045, -0.6),
    (1, 1, 0.2947, 0.2538, 0.050, 0.046, -0.4),
]
SPECS = 7
FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))


def response(beam, x, y):
    _, _, x0, y0, major, minor, theta = beam
    dx, dy = x - x0, y - y0
    along = dx * math.cos(theta) + dy * math.sin(theta)
    across = -dx * math.sin(theta) + dy * math.cos(theta)
    sa, sb = major / FWHM_PER_SIGMA, minor / FWHM_PER_SIGMA
    return math.exp(-0.5 * ((along / sa) ** 2 + (across / sb) ** 2))


def plan(side, tie_first=False):
    """(point_id, role, row, col, x, y) in the order visited."""
    points = [("tie", -1, -1, CENTRE[0], CENTRE[1])] if tie_first else []
    for row in range(side):
        cols = range(side) if row % 2 == 0 else reversed(range(side))
        for col in cols:
            x = CENTRE[0] + (col - (side - 1) / 2) * STEP
            y = CENTRE[1] + (row - (side - 1) / 2) * STEP
            points.append(("grid", row, col, x, y))
        points.append(("tie", -1, -1, CENTRE[0], CENTRE[1]))
    return [(k,) + p for k, p in enumerate(points)]


def write_run(directory, points, t_first):
    """Dwell log on the mapper clock; returns [(t_on, t_off, x, y)] of every flash."""
    os.makedirs(directory, exist_ok=True)
    flashes = []
    period = 1.0 / CHOP_HZ
    with open(os.path.join(directory, "dwells.csv"), "w") as dwells, open(
        os.path.join(directory, "chop_edges.csv"), "w"
    ) as edges:
        dwells.write(
            "point_id,role,row,col,x_m,y_m,sources,t_start,t_end,chop_hz,n_flashes,duty,"
            "enc_sw,enc_nw,enc_ne,enc_se\n"
        )
        edges.write("point_id,t,state\n")
        t = t_first
        for point_id, role, row, col, x, y in points:
            t += 1.5  # move and settle
            start = t
            for k in range(FLASHES):
                on = start + k * period
                off = on + DUTY * period
                edges.write("%d,%.6f,1\n%d,%.6f,0\n" % (point_id, on, point_id, off))
                flashes.append((on, off, x, y))
            end = start + (FLASHES - 1) * period + DUTY * period
            dwells.write(
                "%d,%s,%d,%d,%.6f,%.6f,1,%.6f,%.6f,%g,%d,%g,0,0,0,0\n"
                % (point_id, role, row, col, x, y, start, end, CHOP_HZ, FLASHES, DUTY)
            )
            t = start + FLASHES * period
    return flashes, t + 2.0


def lit_fraction(flashes, cursor, a, b):
    """Fraction of the mapper-time interval [a, b) the source is on, and the flash
    index to start from next time (samples come in time order)."""
    while cursor < len(flashes) and flashes[cursor][1] <= a:
        cursor += 1
    lit, k = 0.0, cursor
    while k < len(flashes) and flashes[k][0] < b:
        lit += max(0.0, min(b, flashes[k][1]) - max(a, flashes[k][0]))
        k += 1
    return lit / (b - a), cursor


def signed32(word):
    return word - (1 << 32) if word >> 31 else word


def write_runfile(fixture, path):
    with open(fixture) as f:
        text = f.read()
    for key, value in [
        ("<RB cc num_rows>", 4),
        ("<RB cc row_len>", 100),
        ("<RB cc data_rate>", 1250),
        ("<RB rc1 data_mode>", 2),
    ]:
        start = text.index(key)
        end = text.index("\n", start)
        text = text[:start] + "%s %08d" % (key, value) + text[end:]
    start = text.index("<CTIME>")
    end = text.index("\n", start)
    text = text[:start] + "<CTIME> %d" % CTIME + text[end:]
    with open(path, "w") as f:
        f.write(text)


def main():
    fixture, out = sys.argv[1], sys.argv[2]
    args = sys.argv[3:]
    snr = float(args[args.index("--snr") + 1]) if "--snr" in args else 20.0
    seed = int(args[args.index("--seed") + 1]) if "--seed" in args else 1
    side = int(args[args.index("--side") + 1]) if "--side" in args else SIDE
    drops = "--no-drops" not in args
    netcdf = args[args.index("--netcdf") + 1] if "--netcdf" in args else None
    drop_record = int(args[args.index("--drop-record") + 1]) if "--drop-record" in args else None
    per_file = int(args[args.index("--records-per-file") + 1]) if "--records-per-file" in args else 100
    rng = random.Random(seed)
    os.makedirs(out, exist_ok=True)

    names = ["m0r%02dc%02d" % (row, col) for row in range(ROWS) for col in range(COLS)]
    # Channel roles: the first 28 see the four beams (7 spectral channels each), then
    # two dead channels, a noisy one and a flux-jumping one (all mapped, marked good).
    channels = []
    for k, name in enumerate(names):
        if k < 4 * SPECS:
            beam = BEAMS[k // SPECS]
            channels.append(dict(name=name, beam=beam, spec=k % SPECS, kind="good"))
        else:
            kind = ["dead", "dead", "noisy", "jumps"][k - 4 * SPECS]
            channels.append(dict(name=name, beam=BEAMS[0], spec=SPECS + k - 4 * SPECS, kind=kind))
    noise = 200.0  # counts per sample (white)
    for c in channels:
        c["gain"] = rng.uniform(0.6, 1.4)
        c["sigma"] = noise * rng.uniform(0.8, 1.25) * (40.0 if c["kind"] == "noisy" else 1.0)
        c["level"] = rng.uniform(-2e5, 2e5)
        c["red"] = [0.0, 0.0, 0.0]
    peak = snr * noise  # signal of the peak at unit gain (counts)

    points = plan(side, "--tie-first" in args)
    t_first_mapper = CTIME - CLOCK_OFFSET + 1.0
    flashes, t_last_mapper = write_run(os.path.join(out, "run"), points, t_first_mapper)
    frames = int((t_last_mapper + CLOCK_OFFSET - CTIME) * RATE)
    if not drops:
        frames = -(-frames // 100) * 100  # whole records of 100 frames
    kept = []  # (frame, values) of every frame written, for the netCDF copy
    burst = frames // 2
    jump_frame = frames // 3

    write_runfile(fixture, os.path.join(out, "mce0.dat.run"))
    dt = 1.0 / RATE
    lag = math.exp(-dt / TAU)
    # 1/f: three AR(1) processes a decade apart in time constant, each with a stationary
    # spread of half the white noise (roughly equal power per decade: a knee near 0.3 Hz).
    red_poles = []
    for tau in (0.5, 5.0, 50.0):
        r = math.exp(-dt / tau)
        red_poles.append((r, 0.5 * math.sqrt(1.0 - r * r)))
    common = 0.0
    lagged = [0.0] * len(channels)
    cursor = 0
    status = 1 << 10  # readout card 1, 8 columns
    with open(os.path.join(out, "mce0.dat"), "wb") as data_file:
        for frame in range(frames):
            t_detector = CTIME + frame * dt
            # The sample integrates the 10 ms before its time; the source runs on the
            # mapper clock.
            a = t_detector - dt - CLOCK_OFFSET
            lit, cursor = lit_fraction(flashes, cursor, a, a + dt)
            if lit > 0.0:
                position = flashes[cursor][2], flashes[cursor][3]
            gain = 1.0 + DRIFT * frame / frames
            common += rng.gauss(0.0, 3.0)
            words = []
            for k, c in enumerate(channels):
                signal = lit * peak * c["gain"] * gain * response(c["beam"], *position) if lit > 0.0 else 0.0
                lagged[k] = lag * lagged[k] + (1.0 - lag) * signal
                red = c["red"]
                for j, (r, innovation) in enumerate(red_poles):
                    red[j] = r * red[j] + rng.gauss(0.0, innovation * c["sigma"])
                value = c["level"] + lagged[k] + sum(red) + common + rng.gauss(0.0, c["sigma"])
                if rng.random() < SPIKE_RATE:
                    value += rng.choice((-1.0, 1.0)) * SPIKE_SIGMA * c["sigma"]
                if c["kind"] == "dead":
                    value = 12345.0
                elif c["kind"] == "jumps" and frame >= jump_frame:
                    value += 400.0 * c["sigma"]
                words.append(int(round(value)) & 0xFFFFFFFF)
            # (Never the first frame: its time is the runfile's CTIME.)
            dropped = burst <= frame < burst + 20 or (frame > 0 and rng.random() < DROP_RATE)
            if drop_record is not None and frame // 100 == drop_record:
                continue  # the record the archive lost: neither copy has these frames
            if drops and dropped:
                continue  # dropped: the counter moves on, the frame is not written
            kept.append((frame, [signed32(w) for w in words]))
            frame_data = frame_words(status, frame, ROWS, words, row_len=100, data_rate=1250, sync=frame)
            data_file.write(struct.pack("<%dI" % len(frame_data), *frame_data))

    if netcdf is not None:
        # Imported only here: the flat-file generator needs nothing beyond the standard library.
        from time_netcdf import write_archive

        write_archive(netcdf, kept, frames, ROWS, COLS, CTIME, RATE, drop_record, per_file, seed)

    with open(os.path.join(out, "channels.csv"), "w") as f:
        f.write("channel,mce,mux_row,mux_col,feed,pol,spec,good\n")
        for k, c in enumerate(channels):
            f.write("%s,0,%d,%d,%d,%d,%d,1\n" % (c["name"], k // COLS, k % COLS, c["beam"][0], c["beam"][1], c["spec"]))
    with open(os.path.join(out, "truth.csv"), "w") as f:
        f.write("feed,pol,x0_m,y0_m,fwhm_major_m,fwhm_minor_m,theta_rad\n")
        for b in BEAMS:
            f.write("%d,%d,%r,%r,%r,%r,%r\n" % b)
    with open(os.path.join(out, "truth.txt"), "w") as f:
        f.write("clock_offset=%r\n" % CLOCK_OFFSET)
        for kind in ("dead", "noisy", "jumps"):
            f.write("%s=%s\n" % (kind, " ".join(c["name"] for c in channels if c["kind"] == kind)))


if __name__ == "__main__":
    main()
