"""Killing a wall-clock run (SIGINT, SIGTERM, SIGHUP) sends the safe command at once (issues 15, 24)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ssmpc.datasets import read_hdf5

SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from ssmpc.closed_loop import ModelPlant, TrackingSettings
    from ssmpc.closed_loop.runtime import run_on_rig
    from ssmpc.control.testing import PolynomialTestModel
    from ssmpc.datasets import IncrementalTrajectoryWriter, Trajectory
    from ssmpc.hardware.testing import ThreadedRig

    DT = 0.025
    model = PolynomialTestModel().fit()
    t = np.arange(240) * DT
    phase = 2 * np.pi * t / 2.0
    u = 0.5 + np.column_stack([1 + np.sin(phase), 1 - np.sin(phase), 1 + np.cos(phase), 1 - np.cos(phase)])
    reference = Trajectory(time=t, measurements=model.decode(model.simulate(np.zeros(model.n_state_), u, DT)),
                           inputs=u, measurement_names=model.measurement_names_,
                           metadata={"name": "circle", "period_s": 2.0})
    rig = ThreadedRig(ModelPlant(model, DT, np.full(4, 0.5), np.full(4, 8.0)), safe_stop_file=sys.argv[1])

    class MarkedWriter(IncrementalTrajectoryWriter):
        # says when the loop has run 10 steps (HDF5 locks the file while it is written)

        rows = 0

        def append(self, *args):
            super().append(*args)
            self.rows += 1
            if self.rows == 10:
                open(sys.argv[2] + ".running", "w").close()

    def log_to(names, inputs):
        return MarkedWriter(sys.argv[2], names, inputs, flush_interval_s=0.1)

    try:
        run_on_rig(rig, model, reference, TrackingSettings(r_weight=1e-4), duration=30.0,
                   runtime_log_to=log_to)
    except KeyboardInterrupt:
        sys.exit(130)
    """
)


@pytest.mark.parametrize(
    "signal_number", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["SIGINT", "SIGTERM", "SIGHUP"]
)
def test_a_signal_mid_run_sends_the_safe_command_within_one_period(
    tmp_path: Path, signal_number: int
) -> None:
    script, stops, log = tmp_path / "run.py", tmp_path / "safe_stops.txt", tmp_path / "runtime.h5"
    script.write_text(SCRIPT, encoding="utf-8")
    process = subprocess.Popen([sys.executable, str(script), str(stops), str(log)], env=os.environ.copy())
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:  # wait until the loop has run 10 steps
            if Path(str(log) + ".running").exists():
                break
            time.sleep(0.01)
        else:
            pytest.fail("the run did not start within 60 s")
        sent = time.monotonic()
        process.send_signal(signal_number)
        code = process.wait(timeout=20.0)
    finally:
        if process.poll() is None:
            process.kill()
    assert code == 130
    times = [float(line) for line in stops.read_text().split()]
    assert len(times) == 1  # the safe command once (the handler's; the finally does not repeat it)
    assert times[0] - sent < 0.025, f"safe command {1e3 * (times[0] - sent):.1f} ms after the signal"
    runtime_log = read_hdf5(log)[0]
    assert runtime_log.metadata.get("incomplete") is not True  # closed by the finally: readable, whole
    assert runtime_log.time.size >= 10 and "frame_number" in runtime_log.measurement_names
