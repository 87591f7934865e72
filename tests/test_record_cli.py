"""`fleet run --record` and `fleet report RUN.mcap`: the recording alone gives the tables."""

from __future__ import annotations

from pathlib import Path

from fleet_helpers import PAPER, run_fleet

from fleet.mcap.format import message_counts, read_mcap
from fleet.wire.contract import decode_command, decode_sensor


def test_a_recorded_paper_run_rebuilds_its_tables_from_the_mcap_alone(tmp_path: Path) -> None:
    out = tmp_path / "run"
    result = run_fleet("run", str(PAPER), "--out", str(out), "--quiet", "--no-figures",
                       "--record", "--duration", "5")
    assert result.returncode == 0, result.stderr
    mcap = out / "run.mcap"
    counts = message_counts(mcap)
    prefix = next(k for k in counts if k.endswith("/world/sensor/2")).removesuffix(
        "/world/sensor/2")
    for robot in (1, 2, 3):
        assert counts[f"{prefix}/world/sensor/{robot}"] == 500
        assert counts[f"{prefix}/robot/{robot}/cmd"] == 500
    for message in read_mcap(mcap):
        if message.topic.endswith("/cmd"):
            decode_command(message.topic, message.payload)
        elif "/world/sensor/" in message.topic:
            decode_sensor(message.topic, message.payload)
    report = run_fleet("report", str(mcap))
    assert report.returncode == 0, report.stderr
    rebuilt = Path(report.stdout.split("rebuilt from the recording alone: ")[1].split()[0])
    for name in ("states.csv", "errors.csv", "summary.json", "config.yaml"):
        assert (rebuilt / name).read_bytes() == (out / name).read_bytes(), name
    assert (rebuilt / "figures" / "fig6_formation_errors.png").exists()
