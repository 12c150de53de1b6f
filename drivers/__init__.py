"""Device drivers for the Spy-See trolley.

One sub-package per device, each split the same way:

- ``protocol``  pure bytes <-> typed messages, no I/O (fuzzed, shared with the fake)
- ``transport`` moves bytes over the real endpoint, a timeout on every read/write
- ``device``    the small API the daemon uses (open/close/identity/configure/arm/trigger/grab)
- ``fake``      serves the same wire protocol on a real endpoint from a fixture

Drivers never import :mod:`rigd`; the daemon composes them.
"""
