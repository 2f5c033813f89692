"""Exports of rendered frames and their semantics to the formats trainers read (``scenesem export``).

:mod:`.coco` (COCO instance segmentation), with :mod:`.rle` (COCO run-length
encoding in numpy) and :mod:`.tonemap` (linear beauty to 8-bit sRGB).
"""
