"""The run folder's one writer, one reader and one set of metrics, without a fleet."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fleet.runfolder import layout
from fleet.runfolder.metrics import (
    PairStats,
    ellipse_value,
    max_over_pairs,
    pair_figures,
    settling_time,
)
from fleet.runfolder.reader import (
    csv_lines,
    last_recorded_tick,
    read_dicts,
    read_rows,
    read_summary,
    read_table,
    typed_fields,
)
from fleet.runfolder.writer import RunRecorder, TickRows
from fleet.scenario.config import load_config

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.yaml"
TICKS = 12


def _record(out: Path, ticks: int = TICKS, append: bool = False) -> RunRecorder:
    """A run of the paper scenario's three robots whose E halves every tick from 1 m."""
    config = load_config(PAPER)
    recorder = RunRecorder(out, config, append=append)
    with recorder:
        first = 0
        if append:
            last = last_recorded_tick(out, config)
            first = 0 if last is None else last[0] + 1
        for k in range(first, ticks):
            t = k * config.dt
            poses = np.array([[k, 0.0, 0.1], [k - 1.0, 0.0, 0.2], [k - 2.0, 0.0, 0.3]])
            applied = (np.array([1.0, 1.1, 1.2]), np.array([0.1, 0.2, 0.3]))
            e = 0.5 ** k
            errors = (np.array([0.6 * e, 0.6 * e]), np.array([0.8 * e, 0.8 * e]))
            recorder.record_tick(t, TickRows.of(poses, applied, errors), {2: 0.5, 3: 0.25},
                                 sent={2: (1.1, 0.2), 3: (1.2, 0.3)})
        recorder.write_summary({layout.OUTCOME: layout.OUTCOME_COMPLETED})
    return recorder


def test_write_then_read_round_trip_with_newline_line_ends(tmp_path: Path) -> None:
    _record(tmp_path)
    for name, columns in layout.CSV_COLUMNS.items():
        data = (tmp_path / name).read_bytes()
        assert b"\r" not in data, name
        assert data.startswith((",".join(columns) + "\n").encode()), name
    states = read_table(tmp_path / layout.STATES_FILE, layout.STATES_COLUMNS)
    assert len(states["t"]) == 3 * TICKS
    assert states["x"][3] == 1.0 and states["theta"][5] == pytest.approx(0.3)
    errors = read_dicts(tmp_path / layout.ERRORS_FILE, layout.ERRORS_COLUMNS)
    assert [r["follower"] for r in errors[:2]] == ["2", "3"]
    assert float(errors[2]["E"]) == pytest.approx(0.5)
    assert float(errors[0]["ellipse"]) == 0.5
    assert len(read_rows(tmp_path / layout.COMMANDS_FILE, ("robot", "v"))) == 2 * TICKS
    summary = read_summary(tmp_path)
    assert summary is not None
    pair = summary[layout.PAIRS][layout.pair_name(1, 2)]
    assert pair[layout.FINAL_E] == pytest.approx(0.5 ** (TICKS - 1))
    # E = 0.5^k < 0.05 from k = 5 on: tick 5 at dt = 0.01 s.
    assert pair[layout.SETTLING_TIME] == pytest.approx(0.05)
    assert pair[layout.MAX_ELLIPSE] == 0.5


def test_every_number_reads_back_as_the_float_that_was_recorded(tmp_path: Path) -> None:
    """The rows' numbers are written in C in their shortest form (issue 14), NaN rows by the
    csv module: whatever the magnitude (1e-300 to 1e300, subnormals, -0.0, exponents of one
    digit and of three), float() of the field is the float recorded, bit for bit."""
    config = load_config(PAPER)
    rng = np.random.default_rng(7)
    recorded = []
    with RunRecorder(tmp_path, config) as recorder:
        for k in range(200):
            mantissa = rng.uniform(-1.0, 1.0, size=21)
            values = (mantissa * 10.0 ** rng.integers(-300, 300, size=21)).tolist()
            values[k % 21] = [0.0, -0.0, 5e-324, 1e-05, 1e16, 0.1][k % 6]
            poses = np.array(values[:9]).reshape(3, 3)
            applied = (np.array(values[9:12]), np.array(values[12:15]))
            errors = (np.array(values[15:17]), np.array(values[17:19]))
            ellipses = {2: values[19], 3: math.nan if k % 10 == 3 else values[20]}
            sent = {2: (values[19], values[20]), 3: (values[20], values[19])}
            t = k * config.dt
            recorder.record_tick(t, TickRows.of(poses, applied, errors), ellipses, sent)
            recorded.append((round(t, 9), poses, applied, errors, ellipses, sent))
    states = read_table(tmp_path / layout.STATES_FILE, layout.STATES_COLUMNS)
    errors_table = read_table(tmp_path / layout.ERRORS_FILE, layout.ERRORS_COLUMNS)
    commands = read_table(tmp_path / layout.COMMANDS_FILE, layout.COMMANDS_COLUMNS)
    assert len(states["t"]) == 600 and len(errors_table["t"]) == 400
    for k, (t, poses, applied, errors, ellipses, sent) in enumerate(recorded):
        rows = slice(3 * k, 3 * k + 3)
        assert np.array_equal(states["t"][rows], [t] * 3)
        for c, column in enumerate(("x", "y", "theta")):
            assert np.array_equal(states[column][rows], poses[:, c]), (k, column)
        assert np.array_equal(states["v"][rows], applied[0]) and np.array_equal(
            states["w"][rows], applied[1])
        pairs = slice(2 * k, 2 * k + 2)
        assert np.array_equal(errors_table["x_err"][pairs], errors[0])
        assert np.array_equal(errors_table["y_err"][pairs], errors[1])
        assert np.array_equal(errors_table["ellipse"][pairs], [ellipses[2], ellipses[3]],
                              equal_nan=True), k
        assert np.array_equal(commands["v"][pairs], [sent[2][0], sent[3][0]])
    assert states["y"][3] == 0.0 and np.signbit(states["y"][3])  # tick 1's -0.0
    text = (tmp_path / layout.ERRORS_FILE).read_text()
    assert "nan" in text and "null" not in text


def test_a_cut_last_line_is_not_a_row(tmp_path: Path) -> None:
    _record(tmp_path)
    path = tmp_path / layout.ERRORS_FILE
    n = len(read_rows(path, layout.ERRORS_COLUMNS))
    with open(path, "a") as f:
        f.write("0.12,1,2,0.001,0.001,0.0014,1.2")  # no newline: "1.2" may be "1.2e-05"
    assert len(read_rows(path, layout.ERRORS_COLUMNS)) == n
    with open(path, "a") as f:
        f.write("\n0.13,1,2,0.1\n")  # a short last row, newline or not
    assert len(read_rows(path, layout.ERRORS_COLUMNS)) == n + 1


def test_a_malformed_middle_row_names_the_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / layout.STATES_FILE
    path.write_text("t,robot,x,y,theta,v,w\n0,1,0,0,0,1,0\n0,2,oops,0,0,1,0\n0,3,0,0,0,1,0\n")
    with pytest.raises(ValueError, match=r"states\.csv: line 3 is malformed"):
        read_table(path, layout.STATES_COLUMNS)


def test_a_table_reads_as_each_field_parsed_alone(tmp_path: Path) -> None:
    """Whole (numpy's parser) or row by row (a cut or malformed row), a table's numbers are
    float() of its fields, in the header's order whatever the file's column order."""
    path = tmp_path / layout.ERRORS_FILE
    rows = ["0,1,2,1e-05,-0.0,nan,0.1", "0.01,1,2,inf,2.5E+3,0.30000000000000004,-inf"]
    path.write_text("leader,follower,t,x_err,y_err,E,ellipse\n" + "\n".join(rows) + "\n")
    expected = [[float(f) for f in row.split(",")] for row in rows]
    order = ["leader", "follower", "t", "x_err", "y_err", "E", "ellipse"]
    for cut in ("", "0.02,1,2,0.1"):  # whole, then with a cut last line (the careful reader)
        with open(path, "a") as f:
            f.write(cut)
        table = read_table(path, layout.ERRORS_COLUMNS)
        for c in layout.ERRORS_COLUMNS:
            column = [row[order.index(c)] for row in expected]
            assert np.array_equal(table[c], column, equal_nan=True), c
            assert str(table[c][0]) == str(column[0])  # -0.0 stays -0.0


def test_a_resumed_writer_continues_after_the_last_complete_tick(tmp_path: Path) -> None:
    _record(tmp_path, ticks=6)
    whole = tmp_path / "whole"
    _record(whole)
    # A world killed mid-tick: robot 3's row of tick 6 never made it, robot 1's is cut.
    with open(tmp_path / layout.STATES_FILE, "a") as f:
        f.write("0.06,1,6.0,0.0,0.1,1.0,0.1\n0.06,2,5.0,0.0,0.2,1")
    _record(tmp_path, append=True)
    for name in layout.CSV_COLUMNS:
        assert (tmp_path / name).read_bytes() == (whole / name).read_bytes(), name
    assert read_summary(tmp_path) == read_summary(whole)


def test_csv_lines_give_the_file_back_exactly(tmp_path: Path) -> None:
    path = tmp_path / "x.csv"
    path.write_bytes(b"t,robot,v\n0,1,0.5\n0.1,1,nan\n0.2,1,0.")
    header, lines, tail = csv_lines(path)
    assert header + "".join(lines) + tail == path.read_text()
    assert tail == "0.2,1,0."
    assert typed_fields(["t", "robot", "v"], lines[1]) == {"t": 0.1, "robot": 1, "v": None}
    assert typed_fields(["t", "robot"], lines[0]) == {}


def test_settling_time_on_a_known_answer() -> None:
    t = np.round(np.arange(0.0, 10.0, 0.1), 10)
    # Below at 3 s, back above from 5 s to 6 s, below for good from 6 s.
    e = np.where(t < 3.0, 1.0, 0.01)
    e = np.where((t >= 5.0) & (t < 6.0), 0.2, e)
    assert settling_time(t, e) == pytest.approx(6.0)
    assert settling_time(t, np.full_like(t, 0.01)) == 0.0  # below from the first sample
    assert settling_time(t, np.where(t < 9.9, 0.01, 1.0)) is None  # ends above
    assert settling_time(t, np.where(t < 9.9, 0.01, math.nan)) is None  # NaN is not below
    assert settling_time([], []) is None
    # The streaming form (the world's summary) gives the same answer.
    stats = PairStats(1, 2)
    for tk, ek in zip(t, e):
        stats.update(float(tk), float(ek), 0.0)
    assert stats.as_dict()[layout.SETTLING_TIME] == pytest.approx(6.0)
    figures = pair_figures(t, e, np.zeros_like(t))
    assert figures["settling_time"] == pytest.approx(6.0)
    assert figures["max_E_after_20s"] is None  # the data ends before 20 s


def test_ellipse_value_and_max_over_pairs() -> None:
    a, b = math.sqrt(2.0), math.sqrt(32.0)
    assert ellipse_value(a, 0.0, a, b) == pytest.approx(1.0)
    assert ellipse_value(1.0, 4.0, a, b) == pytest.approx(0.5 + 0.5)
    arr = ellipse_value(np.array([a, 0.0]), np.array([0.0, b / 2]), a, b)
    assert arr.tolist() == pytest.approx([1.0, 0.25])
    pairs = {"1->2": {"final_E": 0.1, "s": 2.0}, "2->3": {"final_E": 0.3, "s": None}}
    assert max_over_pairs(pairs, "final_E") == 0.3
    assert max_over_pairs(pairs, "s") is None
    assert max_over_pairs({}, "final_E") is None


def test_partial_summary_is_none_or_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / layout.SUMMARY_FILE).write_text('{"pairs": {')
    assert read_summary(tmp_path) is None
    with pytest.raises(ValueError, match="unreadable summary.json"):
        read_summary(tmp_path, strict=True)
    (tmp_path / layout.SUMMARY_FILE).write_text(json.dumps({"outcome": "completed"}))
    assert read_summary(tmp_path, strict=True) == {"outcome": "completed"}


def test_what_a_failed_process_said_last_is_no_routine_record(tmp_path: Path) -> None:
    """`fleet run` quotes it when the world dies without a summary: at --log-level info the
    last line was whatever the world was doing ("all robots alive ..."), not a cause."""
    from fleet.runfolder.outdir import last_log_line

    log = tmp_path / "world.log"
    log.write_text(
        "2026-12-24 05:50:42,001 world fleet.world INFO waiting for robots [1, 2, 3]\n"
        "2026-12-24 05:50:42,002 world fleet.world WARNING tick 4: no answer from [2]\n"
        "2026-12-24 05:50:42,790 world fleet.world INFO all robots alive after 0.032 s\n"
        "2026-12-24 05:50:42,791 world fleet.world DEBUG tick 5\n\n")
    assert last_log_line(log) == \
        "2026-12-24 05:50:42,002 world fleet.world WARNING tick 4: no answer from [2]"
    log.write_text("2026-12-24 05:50:42,001 world fleet.world INFO waiting for robots\n"
                   "error: zenoh: Can not create a new TCP listener bound to ...\n")
    assert last_log_line(log) == "error: zenoh: Can not create a new TCP listener bound to ..."
    log.write_text("2026-12-24 05:50:42,001 world fleet.world INFO waiting for robots\n")
    assert last_log_line(log) is None
    assert last_log_line(tmp_path / "none.log") is None


def test_the_last_words_are_quoted_for_an_exit_of_its_own_only(tmp_path: Path) -> None:
    from fleet.runfolder.outdir import last_words

    log = tmp_path / "viewer.log"
    log.write_text("2026-12-24 05:58:05,046 view fleet.mcap.live ERROR the port is taken\n")
    assert last_words(1, log) == ": 2026-12-24 05:58:05,046 view fleet.mcap.live ERROR " \
                                 "the port is taken"
    assert last_words(-9, log) == ""  # a SIGKILL: nothing it said is the cause
    assert last_words(0, log) == last_words(None, log) == ""
