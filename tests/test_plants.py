"""PlantTracker rules and relabel(): sequences of decoded labels -> plant rows."""

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rigd.plants import BLANK_ROW, PlantRow, PlantTracker, SeenCode, TriggerLabels, relabel


def feed(tracker, seq, start=0):
    """seq items: None (nothing), "?" (detected but unread), "A" or ("A", "B") (decoded texts)."""
    events = []
    for i, item in enumerate(seq, start=start):
        if item is None:
            lab = TriggerLabels(i)
        elif item == "?":
            lab = TriggerLabels(i, detected_but_unread=True)
        else:
            texts = (item,) if isinstance(item, str) else item
            lab = TriggerLabels(i, [SeenCode(t, "rig0", 0.5 + 0.1 * k) for k, t in enumerate(texts)])
        events += tracker.observe(lab)
    return events


def spans(tracker):
    return [(r.plant_id, r.first_trigger, r.last_trigger, r.decode_count) for r in tracker.rows()]


def test_each_trigger_goes_to_the_label_seen_last_and_leading_triggers_backfill():
    t = PlantTracker()
    seq = [None, None, "A", "A", None, "A", None, "B", "B", None, None, "C"]
    events = feed(t, seq)
    assert spans(t) == [("A", 0, 6, 3), ("B", 7, 10, 2), ("C", 11, 11, 1)]
    assert [t.plant_of(i) for i in range(len(seq))] == list("AAAAAAABBBBC")
    assert [e[0] for e in events] == ["info"] * 3 and "plant B from trigger 7" in events[1][2]
    assert t.rows()[0].rig == "rig0" and t.rows()[0].quality == pytest.approx(0.5)


def test_leading_none_leaves_triggers_before_the_first_label_unassigned():
    t = PlantTracker(leading="none")
    feed(t, [None, None, "A", None])
    assert spans(t) == [("A", 2, 3, 1)]
    assert t.plant_of(0) is None and t.plant_of(3) == "A"


def test_two_labels_in_view_the_newest_wins_without_flip_flop():
    t = PlantTracker()
    feed(t, ["A", "A", ("A", "B"), ("B", "A"), ("A", "B"), "B", "B"])
    assert spans(t) == [("A", 0, 1, 5), ("B", 2, 6, 5)]


def test_an_older_label_seen_alone_again_does_not_take_triggers_back():
    t = PlantTracker()
    feed(t, ["A", ("A", "B"), "A", None, "B", "A"])
    assert spans(t) == [("A", 0, 0, 4), ("B", 1, 5, 2)]


def test_unknown_plant_followed_by_the_previous_label_is_merged_back():
    t = PlantTracker(min_unread=2)
    feed(t, ["A", "A"])
    t.take_changed()
    events = feed(t, ["?", "?", "?"], start=2)
    assert spans(t) == [("A", 0, 1, 2), ("unknown-1", 2, 4, 0)]
    assert t.take_changed()[-1][1].plant_id == "unknown-1"
    events += feed(t, ["A", None, "B"], start=5)
    assert spans(t) == [("A", 0, 6, 3), ("B", 7, 7, 1)]
    changed = dict(t.take_changed())
    assert changed[1] == BLANK_ROW and changed[0].last_trigger == 6 and changed[2].plant_id == "B"
    assert any("unknown-1 (triggers 2..4) was A" in e[2] for e in events)
    # The next unknown still gets a new number: ids already reported are never reused.
    feed(t, ["?", "?"], start=8)
    assert spans(t)[-1] == ("unknown-2", 8, 9, 0)


def test_labels_first_read_together_one_owns_the_triggers_the_other_is_kept_with_none():
    t = PlantTracker()
    feed(t, [("A", "B"), None, "C"])
    rows = {r.plant_id: r for r in t.rows()}
    owner = t.plant_of(0)
    other = ({"A", "B"} - {owner}).pop()
    assert (rows[owner].first_trigger, rows[owner].last_trigger) == (0, 1)
    assert (rows[other].first_trigger, rows[other].last_trigger, rows[other].decode_count) == (-1, -1, 1)


def test_unreadable_label_becomes_unknown_plant_with_a_warning():
    t = PlantTracker(min_unread=2)
    events = feed(t, ["A", "A", None, "?", None, "?", "?", "?", None, "B", "?", "B"])
    # One stray unreadable frame (3, then 5 alone-ish) changes nothing; 5..7 is a run of 3.
    assert spans(t) == [("A", 0, 4, 2), ("unknown-1", 5, 8, 0), ("B", 9, 11, 2)]
    warns = [e for e in events if e[0] == "warning"]
    assert len(warns) == 1 and "unknown-1" in warns[0][2] and "triggers 5..6" in warns[0][2]
    assert t.rows()[1].rig == "" and t.rows()[1].quality == 0.0


def test_unknowns_are_numbered_and_an_unread_run_before_any_label_takes_the_leading_triggers():
    t = PlantTracker(min_unread=2)
    feed(t, [None, "?", "?", "A", "?", "?", "?", "B"])
    assert spans(t) == [("unknown-1", 0, 2, 0), ("A", 3, 3, 1), ("unknown-2", 4, 6, 0), ("B", 7, 7, 1)]


def test_out_of_order_arrival_gives_the_same_rows_as_in_order():
    seq = [None, "A", "A", None, "?", "?", "B", None, ("B", "C"), "C", None, "?", None]
    ref = PlantTracker()
    feed(ref, seq)
    labs = []
    for i, item in enumerate(seq):
        if item is None:
            labs.append(TriggerLabels(i))
        elif item == "?":
            labs.append(TriggerLabels(i, detected_but_unread=True))
        else:
            texts = (item,) if isinstance(item, str) else item
            labs.append(TriggerLabels(i, [SeenCode(x, "rig0", 0.5 + 0.1 * k) for k, x in enumerate(texts)]))
    for seed in range(5):
        random.Random(seed).shuffle(labs)
        t = PlantTracker()
        for lab in labs:
            t.observe(lab)
        t.flush()
        assert t.rows() == ref.rows()


def test_take_changed_reports_only_rows_touched_since_last_call():
    t = PlantTracker()
    feed(t, ["A", "A"])
    first = t.take_changed()
    assert [(s, r.plant_id) for s, r in first] == [(0, "A")]
    assert t.take_changed() == []
    feed(t, ["B"], start=2)
    assert [(s, r.plant_id, r.first_trigger) for s, r in t.take_changed()] == [(1, "B", 2)]


ROWS = [PlantRow("A", "rig0", 0, 9, 5, 0.9), PlantRow("unknown-1", "", 10, 19, 0, 0.0),
        PlantRow("C", "rig0", 20, 29, 4, 0.7)]


def test_relabel_renames_the_row_holding_the_trigger():
    rows, what = relabel(ROWS, 12, "P-0042")
    assert [(r.plant_id, r.first_trigger, r.last_trigger) for r in rows] == [
        ("A", 0, 9), ("P-0042", 10, 19), ("C", 20, 29)]
    assert "unknown-1" in what and "P-0042" in what


def test_relabel_to_a_neighbours_id_merges_the_rows():
    rows, _ = relabel(ROWS, 15, "A")
    assert rows[0] == PlantRow("A", "rig0", 0, 19, 5, 0.9) and len(rows) == 2


def test_relabel_split_moves_only_the_tail():
    rows, what = relabel(ROWS, 25, "D", split=True)
    assert [(r.plant_id, r.first_trigger, r.last_trigger) for r in rows] == [
        ("A", 0, 9), ("unknown-1", 10, 19), ("C", 20, 24), ("D", 25, 29)]
    assert "split" in what


def test_relabel_rejects_a_trigger_outside_every_row_and_an_empty_id():
    with pytest.raises(ValueError, match="trigger 99 belongs to no plant row"):
        relabel(ROWS, 99, "X")
    with pytest.raises(ValueError, match="empty"):
        relabel(ROWS, 5, "  ")


ITEM = st.one_of(st.none(), st.just("?"), st.sampled_from("ABCDE"),
                 st.tuples(st.sampled_from("ABCDE"), st.sampled_from("ABCDE")))


@settings(max_examples=150, deadline=None)
@given(st.lists(ITEM, min_size=1, max_size=60), st.integers(1, 3), st.sampled_from(["first", "none"]))
def test_rows_tile_the_scan_without_overlap(seq, min_unread, leading):
    t = PlantTracker(min_unread=min_unread, leading=leading)
    feed(t, seq)
    all_rows = t.rows()
    assert all((r.first_trigger < 0) == (r.last_trigger < 0) for r in all_rows)
    rows = sorted((r for r in all_rows if r.first_trigger >= 0), key=lambda r: r.first_trigger)
    for a, b in zip(rows, rows[1:]):
        assert a.last_trigger + 1 == b.first_trigger, rows  # contiguous, never overlapping
    assigned = [i for i in range(len(seq)) if t.plant_of(i) is not None]
    if rows:
        assert assigned == list(range(rows[0].first_trigger, rows[-1].last_trigger + 1))
        assert rows[-1].last_trigger == len(seq) - 1
        for r in rows:
            assert all(t.plant_of(i) == r.plant_id for i in range(r.first_trigger, r.last_trigger + 1))
    else:
        assert assigned == []
    if leading == "first" and rows:
        assert rows[0].first_trigger == 0
    # decode_count = number of triggers on which that text was decoded
    for r in all_rows:
        if not r.plant_id.startswith("unknown-"):
            expect = sum(1 for x in seq if x == r.plant_id or (isinstance(x, tuple) and r.plant_id in x))
            assert r.decode_count == expect
    texts = {x for item in seq if item not in (None, "?") for x in (item if isinstance(item, tuple) else (item,))}
    assert {r.plant_id for r in all_rows if not r.plant_id.startswith("unknown-")} == texts
    assert all(r.first_trigger >= 0 for r in all_rows if r.plant_id.startswith("unknown-"))


def test_relabel_absorbs_a_row_of_that_id_which_owned_no_trigger():
    rows = ROWS + [PlantRow("B", "rig0", -1, -1, 2, 0.6)]
    new, _ = relabel(rows, 12, "B")
    assert [(r.plant_id, r.first_trigger, r.last_trigger, r.decode_count) for r in new] == [
        ("A", 0, 9, 5), ("B", 10, 19, 2), ("C", 20, 29, 4)]
    assert new[1].rig == "rig0" and new[1].quality == pytest.approx(0.6)


def test_qr_codes_that_are_not_plant_labels_are_ignored_with_one_warning():
    # the label format is one rule for the QR path and `rigd session label` (rigd.plants.plant_id_problem)
    from rigd.plants import plant_id_problem

    t = PlantTracker()
    events = feed(t, ["A", ("A", "http://x y"), "http://x y", "B"])
    assert spans(t) == [("A", 0, 2, 2), ("B", 3, 3, 1)]
    warned = [e for e in events if e[0] == "warning" and "not a plant label" in e[2]]
    assert len(warned) == 1 and "http://x y" in warned[0][2]
    assert plant_id_problem("SPICY-G017-P03") is None and plant_id_problem("unknown-3") is None
    for bad in ("a b;rm", "", "-x", "P" * 65, "é"):
        assert plant_id_problem(bad)
