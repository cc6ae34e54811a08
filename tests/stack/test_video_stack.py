"""``m3p2i up push-pull --until-done --video out.mp4``: the stack over Zenoh in lock-step,
its States on the bus rendered into a playable MP4 (one frame a control period)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from m3p2i_aip.bench.netutil import free_loopback_endpoint
from m3p2i_aip.services.render.video import read_frames, video_info

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_up_writes_a_video_of_the_stack_episode(tmp_path: Path) -> None:
    video, doc = tmp_path / "up.mp4", tmp_path / "up.json"
    proc = subprocess.run(
        [sys.executable, "-m", "m3p2i_aip.cli.main", "up", "push-pull", "--case",
         "middle-corner", "--until-done", "--quiet", "--listen", free_loopback_endpoint(),
         "--video", str(video), "--video-size", "320x240", "--json", str(doc)],
        capture_output=True, text=True, timeout=900, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(doc.read_text())
    info = video_info(video)
    steps = round(result["time"] / 0.04) + 1  # the States of t = 0 .. the goal's
    # the frames stop at the goal's State, however long the stack stepped on after it
    assert info.fps == 25.0 and steps - 2 <= info.frames - 25 <= steps, (info, steps)
    frames = read_frames(video)
    assert np.abs(frames[0].astype(int) - frames[info.frames - 26]).mean() > 0.5
    assert f"video: {video}" in proc.stdout
