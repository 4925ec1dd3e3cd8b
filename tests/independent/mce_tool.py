"""Independent MCE flat-file writer and reader (standard library only), written from
the format's description (UBC mce_data.py layout), for cross-checking hotspot.

usage:
  mce_tool.py write OUT MODE NFRAMES [--corrupt K] [--gap K] [--truncate]
      writes OUT (4 cards x 8 columns x 33 rows) and OUT.expected.csv
      (frame_counter,channel,value for every 37th channel of every good frame)
  mce_tool.py read FILE MODE
      prints frame_counter,channel,value for every 37th channel of every frame whose
      checksum is good
"""
import struct
import sys

ROWS, COLS, CARDS, HEADER = 33, 8, 4, 43
# mode: (bit start, bit count, scale) of the default field; (start, count) of the flux-jump field
FIELDS = {1: (0, 32, 2.0 ** -12, None), 2: (0, 32, 1.0, None), 10: (7, 25, 8.0, (0, 7))}


def signed(value, bits):
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >> (bits - 1) else value


def field_value(word, start, count):
    return signed(word >> start, count)


def synthetic(frame, channel, count):
    # A deterministic spread of values over the field's whole signed range.
    x = (frame * 2654435761 + channel * 40503 + 12345) % (1 << 32)
    return signed(x, count)


def frame_words(status, counter, rows, data, row_len=92, data_rate=45, num_rows=None, sync=0):
    """One frame as unsigned words: 43 header words, the data block, the XOR checksum."""
    header = [0] * HEADER
    header[0], header[1], header[2], header[3], header[4] = status, counter, row_len, rows, data_rate
    header[6], header[9], header[10] = 6, rows if num_rows is None else num_rows, sync
    words = [w & 0xFFFFFFFF for w in header + data]
    checksum = 0
    for w in words:
        checksum ^= w
    words.append(checksum)
    return words


def write(path, mode, nframes, corrupt=None, gap=None, truncate=False):
    start, count, scale, fj = FIELDS[mode]
    status = sum(1 << (10 + i) for i in range(CARDS))  # cards present, 8 columns (0)
    expected = []
    counter = 1000
    with open(path, "wb") as out:
        for frame in range(nframes):
            if gap is not None and frame == gap:
                counter += 3  # three frames lost
            data = []
            for row in range(ROWS):
                for card in range(CARDS):
                    for col in range(COLS):
                        channel = row * CARDS * COLS + card * COLS + col
                        v = synthetic(frame, channel, count)
                        word = (v << start) & 0xFFFFFFFF
                        if fj is not None:
                            word |= (frame % 64 - 32) & ((1 << fj[1]) - 1)
                        data.append(word)
                        if channel % 37 == 0 and frame != corrupt:
                            expected.append((counter, channel, v * scale))
            words = frame_words(status, counter, ROWS, data, sync=500 + frame)
            if frame == corrupt:
                words[HEADER + 5] ^= 0x10
            out.write(struct.pack("<%dI" % len(words), *words))
            counter += 1
        if truncate:
            out.write(b"\x00" * (4 * (HEADER + 10)))
    with open(path + ".expected.csv", "w") as f:
        f.write("frame_counter,channel,value\n")
        for c, ch, v in expected:
            f.write("%d,%d,%r\n" % (c, ch, v))


def read(path, mode):
    start, count, scale, _ = FIELDS[mode]
    with open(path, "rb") as f:
        blob = f.read()
    status = struct.unpack_from("<I", blob, 0)[0]
    cards = [i for i in range(4) if status & (1 << (10 + i))]
    cols = (status >> 16) & 0xF or 8
    rows = struct.unpack_from("<i", blob, 12)[0]
    words_per_frame = HEADER + rows * cols * len(cards) + 1
    print("frame_counter,channel,value")
    for k in range(len(blob) // (4 * words_per_frame)):
        words = struct.unpack_from("<%dI" % words_per_frame, blob, 4 * k * words_per_frame)
        checksum = 0
        for w in words:
            checksum ^= w
        if checksum != 0:
            continue
        data = words[HEADER:-1]
        # Rectangle mode: rows of (card, column) blocks.
        for row in range(rows):
            for ci, card in enumerate(cards):
                for col in range(cols):
                    channel = row * cols * len(cards) + ci * cols + col
                    if channel % 37 == 0:
                        word = data[row * cols * len(cards) + ci * cols + col]
                        print("%d,%d,%r" % (words[1], channel, field_value(word, start, count) * scale))


def main():
    if sys.argv[1] == "write":
        args = sys.argv[2:]
        opt = lambda name: int(args[args.index(name) + 1]) if name in args else None
        write(args[0], int(args[1]), int(args[2]), opt("--corrupt"), opt("--gap"), "--truncate" in args)
    else:
        read(sys.argv[2], int(sys.argv[3]))


if __name__ == "__main__":
    main()
