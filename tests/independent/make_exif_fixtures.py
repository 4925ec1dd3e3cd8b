"""Writes the EXIF fixtures of tests/fixtures/exif/ with Pillow (a real EXIF writer), once.

Run from the repository root: python3 tests/independent/make_exif_fixtures.py
Each is a 32 x 24 grey JPEG; what hotspot must read from it is in the file name's README row.
"""
from PIL import Image

EXIF_IFD = 0x8769
DATETIME_ORIGINAL, OFFSET_TIME_ORIGINAL, SUBSEC_TIME_ORIGINAL = 0x9003, 0x9011, 0x9291
ORIENTATION = 0x0112


def write(path, datetime, subsec=None, offset=None, orientation=None):
    image = Image.new("L", (32, 24), 128)
    exif = Image.Exif()
    if orientation is not None:
        exif[ORIENTATION] = orientation
    ifd = exif.get_ifd(EXIF_IFD)
    ifd[DATETIME_ORIGINAL] = datetime
    if subsec is not None:
        ifd[SUBSEC_TIME_ORIGINAL] = subsec
    if offset is not None:
        ifd[OFFSET_TIME_ORIGINAL] = offset
    image.save(path, exif=exif, quality=90)


write("tests/fixtures/exif/phone_offset.jpg", "2026:03:14 09:26:53", subsec="250", offset="-07:00", orientation=6)
write("tests/fixtures/exif/camera_local.jpg", "2026:03:14 16:26:54")
