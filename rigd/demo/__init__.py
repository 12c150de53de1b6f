"""The built-in fake trolley: every fake device on a real endpoint, fed by the simulator.

`rigd demo` and `bench/acquisition.py` run the real daemon through the real
drivers against this trolley; see :mod:`rigd.demo.trolley` and :mod:`rigd.demo.run`.
"""
