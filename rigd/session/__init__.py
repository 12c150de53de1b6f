"""rigd's HDF5 session store: SWMR writer thread, typed reader, recovery, preview.

Layout and compatibility rules: docs/session-format.md.
"""

from rigd.session.errors import SessionError
from rigd.session.layout import FORMAT, FORMAT_VERSION, STATUS_CODES, STATUS_NAMES, RigSpec, SessionSpec
from rigd.session.reader import SessionInfo, SessionReader, open_session
from rigd.session.records import DepthRecord, RigFrame, TriggerRecord, rig_frame
from rigd.session.writer import SessionWriter, writer_options

open = open_session  # the spelling: rigd.session.open(path)

__all__ = [
    "FORMAT", "FORMAT_VERSION", "STATUS_CODES", "STATUS_NAMES", "DepthRecord", "RigFrame", "RigSpec",
    "SessionError", "SessionInfo", "SessionReader", "SessionSpec", "SessionWriter", "TriggerRecord",
    "TriggerRecord", "open", "open_session", "rig_frame", "writer_options",
]
