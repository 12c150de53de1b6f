"""The acquisition daemon: trigger scheduler, capture pipeline, control socket, state machine.

Entry point for in-process use (tests, the demo)::

    from rigd.daemon.service import Daemon
    d = Daemon(cfg, device_factory=..., session_dir=...)
    d.start(); d.scan_start(row="R12"); ...; d.scan_stop(); d.stop()
"""
