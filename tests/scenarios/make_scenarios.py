"""Writes the scenario step files (run: python -m tests.scenarios.make_scenarios). The JSONL files are committed;
this script documents how their numbers were chosen."""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).parent
DT = 0.5


def step(session: str, seq: int, action: dict[str, str], **fields: object) -> dict[str, object]:
    return {"session_id": session, "seq": seq, "timestamp": round(seq * DT, 3), "action": action, **fields}


STRAIGHT_FAST = {"lateral": "straight", "longitudinal": "accelerate"}
KEEP = {"lateral": "straight", "longitudinal": "keep"}


def scenarios() -> dict[str, list[dict[str, object]]]:
    out: dict[str, list[dict[str, object]]] = {}
    out["red_light"] = [
        step(
            "red",
            i,
            STRAIGHT_FAST
            if i != 2
            else {"text": "The ego vehicle is going straight. The ego vehicle is driving with normal speed."},
            environment={"traffic_light": "red"},
            ego={"speed": 8.0},
        )
        for i in range(1, 4)
    ]
    out["green_clear"] = [
        step("green", i, STRAIGHT_FAST, environment={"traffic_light": "green"}, ego={"speed": 10.0})
        for i in range(1, 6)
    ]
    # A pedestrian on the right sidewalk ahead, getting closer step after step: no single frame is alarming,
    # the trend over two earlier steps is.
    out["pedestrian_approaching"] = [
        step(
            "ped",
            i,
            STRAIGHT_FAST,
            ego={"speed": 6.0},
            entities=[
                {
                    "id": "ped1",
                    "class": "pedestrian",
                    "position": [40.0 - 3.0 * i, -3.2],
                    "velocity": [-6.0, 0.0],
                }
            ],
        )
        for i in range(1, 6)
    ]
    # A pedestrian crossing from the left, then hidden behind a parked van for two steps.
    crossing = []
    for i in range(1, 6):
        ents: list[dict[str, object]] = [
            {"id": "van", "class": "truck", "position": [14.0 - 2.0 * i, 4.5], "velocity": [-4.0, 0.0]}
        ]
        if i <= 3:
            ents.append(
                {
                    "id": "ped7",
                    "class": "pedestrian",
                    "position": [15.0 - 2.0 * i, round(4.6 - 0.7 * i, 2)],
                    "velocity": [-4.0, -1.4],
                }
            )
        crossing.append(
            step(
                "occl",
                i,
                {"lateral": "straight", "longitudinal": "accelerate"},
                ego={"speed": 4.0},
                entities=ents,
            )
        )
    out["pedestrian_occluded"] = crossing
    out["occupied_left_lane"] = [
        step(
            "lane",
            i,
            {"lateral": "change_lane_left", "longitudinal": "keep"} if i in (2, 3) else KEEP,
            ego={"speed": 25.0},
            entities=[
                {"id": "car3", "class": "car", "position": [1.0 - 0.5 * i, 3.6], "velocity": [-1.0, 0.0]}
            ],
        )
        for i in range(1, 5)
    ]
    out["cyclist_away"] = [
        step(
            "bike",
            i,
            KEEP,
            ego={"speed": 5.0},
            entities=[
                {"id": "bike1", "class": "cyclist", "position": [15.0 + 1.0 * i, 0.3], "velocity": [2.0, 0.0]}
            ],
        )
        for i in range(1, 6)
    ]
    return out


if __name__ == "__main__":
    for name, steps in scenarios().items():
        (HERE / f"{name}.jsonl").write_text("".join(json.dumps(s) + "\n" for s in steps))
