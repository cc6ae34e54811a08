"""What the soak keeps of a failed episode (bench/soak.py)."""

from __future__ import annotations

from m3p2i_aip.bench.soak import _failure_detail


def test_a_failed_episode_keeps_its_figures_and_last_plans() -> None:
    plans = [{"time": float(i), "alternatives": [{"action": "push"}]} for i in range(5)]
    result = {
        "scenario": "push-pull", "case": "middle-corner", "success": False, "time": 60.0,
        "pos_error": 0.8, "ori_error": 0.1, "controller_hz_median": 17.9, "end": "timeout",
        "alternatives_seen": ["push", "pull"], "plans": plans, "restarts": {},
        "config": {"seed": 187, "wall_s": 61.2},
    }  # fmt: skip
    detail = _failure_detail(result)
    assert detail["pos_error"] == 0.8 and detail["controller_hz_median"] == 17.9
    assert detail["last_plans"] == plans[-3:] and detail["wall_s"] == 61.2
    assert not {"plans", "config", "success", "end"} & set(detail)
