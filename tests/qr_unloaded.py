"""rigd.qr's decoder for tests: the CPU budget alone bounds the work, no wall-clock cap.

The decoder's ``max_wall_ms`` (4 x the budget) protects a loaded trolley PC; in a test it would
make the outcome depend on how busy the machine is (a shared CI runner at load 4 cut the blur
case's variants short). The CPU budget is the same on any machine, so tests read with it alone.
"""

import math
from functools import partial

from rigd.qr import decode as _decode
from rigd.qr import decode_report as _decode_report

decode = partial(_decode, max_wall_ms=math.inf)
decode_report = partial(_decode_report, max_wall_ms=math.inf)
