"""The colours a recording draws its robots in, which vform report reads back: a robot's part, and whether it died."""

ROLE_RGB = {0: (150, 150, 150), 1: (31, 119, 180), 2: (214, 39, 40), 3: (20, 20, 20)}
# a dead robot faint: drawn opaque black, as before the fifty-first session, it looked like the leader
DEAD_RGBA = (0, 0, 0, 60)
# as recorded (RGBA packed in 32 bits), the old opaque black too
DEAD_PACKED = {int.from_bytes(bytes(DEAD_RGBA), "big"), 0x000000FF}
