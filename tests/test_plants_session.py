"""`rigd session label`: relabel a plant row in a real, closed session file written by SessionWriter."""

import h5py
import pytest
import typer
from typer.testing import CliRunner

from rigd.cli.label_cmd import apply_relabel, register_label
from rigd.errors import UserError
from rigd.plants import PlantTracker, SeenCode, TriggerLabels
from rigd.session import RigFrame, RigSpec, SessionSpec, SessionWriter, TriggerRecord, open_session


def _session(tmp_path, seq):
    """A 1-rig session whose /plants comes from a PlantTracker fed ``seq`` (see test_plants.feed)."""
    spec = SessionSpec(row_id="R12", rigs=[RigSpec(name="rig0", colour_shape=(8, 8, 3))], max_plants=8)
    w = SessionWriter(tmp_path, spec, min_free_mb=0)
    w.start()
    tracker = PlantTracker(min_unread=2)
    for i, item in enumerate(seq):
        assert w.submit(TriggerRecord(i, i, i), {"rig0": RigFrame(status="missing")})
        if item == "?":
            lab = TriggerLabels(i, detected_but_unread=True)
        else:
            lab = TriggerLabels(i, [SeenCode(item, "rig0", 0.8)] if item else [])
        for ev in tracker.observe(lab):
            w.event(*ev)
        for slot, r in tracker.take_changed():
            w.set_plant(slot, r.plant_id, r.rig, r.first_trigger, r.last_trigger, r.decode_count, r.quality)
    return w.close()


def _rows(path):
    s = open_session(path)
    try:
        return [(p["plant_id"].decode(), int(p["first_trigger"]), int(p["last_trigger"])) for p in s.plants], \
            s.event_list()
    finally:
        s.file.close()


SEQ = ["A", "A", None, "?", "?", "?", None, "B", "B"]


def test_label_command_renames_unknown_plant_and_logs_an_event(tmp_path):
    path = _session(tmp_path, SEQ)
    rows, events = _rows(path)
    assert rows == [("A", 0, 2), ("unknown-1", 3, 6), ("B", 7, 8)]
    n_before = len(events)
    assert any("unknown-1" in e["message"] for e in events)

    app = typer.Typer()
    session_app = typer.Typer()
    register_label(session_app)
    app.add_typer(session_app, name="session")
    res = CliRunner().invoke(app, ["session", "label", str(path), "--trigger", "4", "--plant", "P-0042"])
    assert res.exit_code == 0, res.output
    rows, events = _rows(path)
    assert rows == [("A", 0, 2), ("P-0042", 3, 6), ("B", 7, 8)]
    assert len(events) == n_before + 1
    last = events[-1]
    assert last["source"] == "session.label" and "P-0042" in last["message"] and "unknown-1" in last["message"]


def test_label_merging_into_a_neighbour_shrinks_plants_and_blanks_the_spare_slot(tmp_path):
    path = _session(tmp_path, SEQ)
    rows, _ = apply_relabel(path, 5, "B")
    assert [(r.plant_id, r.first_trigger, r.last_trigger, r.decode_count) for r in rows] == [
        ("A", 0, 2, 2), ("B", 3, 8, 2)]
    assert _rows(path)[0] == [("A", 0, 2), ("B", 3, 8)]
    with h5py.File(path, "r") as f:
        assert f["plants"][2]["plant_id"] == b""


def test_label_errors_name_the_problem(tmp_path):
    path = _session(tmp_path, SEQ)
    with pytest.raises(UserError, match="trigger 40 belongs to no plant row"):
        apply_relabel(path, 40, "X")
    with pytest.raises(UserError, match="not an HDF5 file"):
        bad = tmp_path / "x.h5"
        bad.write_text("hello")
        apply_relabel(bad, 1, "X")
    with pytest.raises(UserError, match="at most 64"):
        apply_relabel(path, 1, "X" * 65)
    assert _rows(path)[0] == [("A", 0, 2), ("unknown-1", 3, 6), ("B", 7, 8)]  # untouched


def test_rigd_session_label_subprocess_and_user_errors(tmp_path, cli):
    path = _session(tmp_path, SEQ)
    res = cli("session", "label", str(path), "--trigger", "8", "--plant", "P-0099", "--split")
    assert res.returncode == 0, res.stderr
    assert "split B at trigger 8" in res.stderr
    assert _rows(path)[0] == [("A", 0, 2), ("unknown-1", 3, 6), ("B", 7, 7), ("P-0099", 8, 8)]
    res = cli("session", "label", str(path), "--trigger", "77", "--plant", "X")
    assert res.returncode == 2 and "trigger 77 belongs to no plant row" in res.stderr
    assert "Traceback" not in res.stderr
