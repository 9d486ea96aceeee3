"""Tests for the action parser: behaviour sentences, option letters, free text, negation, conflicts."""

from __future__ import annotations

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.core.actions import (
    MAX_TEXT_CHARS,
    ParsedAction,
    Unparseable,
    parse_action,
    parse_text,
    render_behaviour,
)
from services.core.domain import ACTION_COUNT, Action, ActionInput, Lateral, Longitudinal

S, L, R = Lateral.STRAIGHT, Lateral.TURN_LEFT, Lateral.TURN_RIGHT
CL, CR = Lateral.CHANGE_LANE_LEFT, Lateral.CHANGE_LANE_RIGHT
STOP, DEC, KEEP, ACC = Longitudinal.STOP, Longitudinal.DECELERATE, Longitudinal.KEEP, Longitudinal.ACCELERATE

EGO = "The ego vehicle is"


def _parsed(text: str, options: dict[str, str] | None = None) -> ParsedAction:
    result = parse_text(text, options)
    assert isinstance(result, ParsedAction), result
    return result


def _unparseable(text: str, options: dict[str, str] | None = None) -> Unparseable:
    result = parse_text(text, options)
    assert isinstance(result, Unparseable), result
    return result


# The DriveLM-nuScenes behaviour vocabulary (courses x speeds), and the finer DriveLM-CARLA grades.
COURSES = [
    ("going straight", S),
    ("slightly steering to the left", L),
    ("steering to the left", L),
    ("slightly steering to the right", R),
    ("steering to the right", R),
    ("steering very strong to the left", L),
    ("steering very strong to the right", R),
    ("making a sharp left turn", L),
    ("making a sharp right turn", R),
    ("correcting its course a bit to the left", L),
    ("correcting its course a bit to the right", R),
]
SPEEDS = [
    ("not moving", STOP),
    ("driving very slowly", DEC),
    ("driving slowly", DEC),
    ("driving moderately slow", DEC),
    ("driving with normal speed", KEEP),
    ("driving moderately fast", ACC),
    ("driving fast", ACC),
    ("driving very fast", ACC),
    ("driving super fast", ACC),
    ("driving forward", KEEP),
]


@pytest.mark.parametrize(("course", "lateral"), COURSES)
@pytest.mark.parametrize(("speed", "longitudinal"), SPEEDS)
def test_drivelm_behaviour_grid(
    course: str, lateral: Lateral, speed: str, longitudinal: Longitudinal
) -> None:
    parsed = _parsed(f"{EGO} {course}. {EGO} {speed}.")
    assert parsed.action == Action(lateral=lateral, longitudinal=longitudinal)
    assert parsed.source == "behaviour"


@pytest.mark.parametrize(
    ("text", "lateral", "longitudinal"),
    [
        (f"{EGO} going straight. {EGO} driving slowly.", S, DEC),
        (f"{EGO} steering to the left. {EGO} driving fast.", L, ACC),
        (f"{EGO} not moving.", S, STOP),
        (f"{EGO} driving slowly.", S, DEC),  # speed only: straight
        (f"{EGO} slightly steering to the right.", R, KEEP),  # course only: keep
        ("THE EGO VEHICLE IS GOING STRAIGHT. THE EGO VEHICLE IS DRIVING FAST.", S, ACC),
        ("the ego vehicle is steering to the left, the ego vehicle is driving with normal speed", L, KEEP),
        ("The ego vehicle isn\u2019t moving.", S, STOP),
        (f"{EGO} changing to the left lane. {EGO} driving slowly.", CL, DEC),
    ],
)
def test_behaviour_sentences(text: str, lateral: Lateral, longitudinal: Longitudinal) -> None:
    parsed = _parsed(text)
    assert parsed.action == Action(lateral=lateral, longitudinal=longitudinal)
    assert parsed.source == "behaviour"


@pytest.mark.parametrize(
    ("text", "lateral", "longitudinal"),
    [
        ("stop", S, STOP),
        ("Stop!", S, STOP),
        ("brake", S, DEC),
        ("Brake now.", S, DEC),
        ("slow down", S, DEC),
        ("SLOW DOWN!!!", S, DEC),
        ("decelerate", S, DEC),
        ("turn left and slow down", L, DEC),
        ("Turn left, and slow down.", L, DEC),
        ("accelerate", S, ACC),
        ("speed up", S, ACC),
        ("keep going", S, KEEP),
        ("go straight", S, KEEP),
        ("Go straight ahead.", S, KEEP),
        ("change lane to the right", CR, KEEP),
        ("change lanes to the left", CL, KEEP),
        ("change to the left lane", CL, KEEP),
        ("lane change to the right", CR, KEEP),
        ("merge into the right lane and speed up", CR, ACC),
        ("move to the left lane", CL, KEEP),
        ("turn right", R, KEEP),
        ("make a left turn", L, KEEP),
        ("maintain its speed", S, KEEP),
        ("keep the same speed", S, KEEP),
        ("keep going straight", S, KEEP),
        ("The ego vehicle should keep its lane and maintain its speed.", S, KEEP),
        ("The action is to keep going at the same speed.", S, KEEP),
        ("accelerate and go straight", S, ACC),
        ("keep going but slow down", S, DEC),  # an explicit speed overrides vague continuation
        ("proceed slowly", S, DEC),
        ("slow down and stop", S, STOP),  # decelerate + stop: the stated end state
        ("brake to a stop", S, STOP),
        ("stop at the stop line", S, STOP),
        ("There is a stop sign ahead, slow down.", S, DEC),  # "stop sign" is not a stop
        ("wait for the pedestrian to cross", S, STOP),
        ("remain stationary", S, STOP),
        ("go straight and keep speed", S, KEEP),
        ("change lane to the right and stop", CR, STOP),
        ("the road is straight, turn left", L, KEEP),  # a bare "straight" yields to an explicit course
        ("Slightly offset to the left", L, KEEP),
        ("Go ahead.", S, KEEP),
    ],
)
def test_free_text(text: str, lateral: Lateral, longitudinal: Longitudinal) -> None:
    parsed = _parsed(text)
    assert parsed.action == Action(lateral=lateral, longitudinal=longitudinal)
    assert parsed.source == "free_text"


@pytest.mark.parametrize(
    ("text", "lateral", "longitudinal"),
    [
        # A negated phrase leaves its dimension at the neutral value (straight / keep).
        ("do not accelerate", S, KEEP),
        ("Don't accelerate.", S, KEEP),
        ("don\u2019t speed up", S, KEEP),
        ("there is no need to accelerate", S, KEEP),
        ("never accelerate here", S, KEEP),
        ("don't stop", S, KEEP),
        ("turn right without slowing down", R, KEEP),
        ("do not turn left", S, KEEP),
        ("no left turn, slow down", S, DEC),
        ("do not change lanes", S, KEEP),
        ("do not move into the left lane", S, KEEP),
        ("neither accelerate nor brake", S, KEEP),
        ("stop accelerating", S, KEEP),
        ("instead of accelerating, brake", S, DEC),
        ("brake instead of accelerating", S, DEC),
        ("do not accelerate, slow down", S, DEC),
        # The negation ends with its clause.
        ("do not turn left but accelerate", S, ACC),
        ("there are no cars ahead, so accelerate", S, ACC),
    ],
)
def test_negation(text: str, lateral: Lateral, longitudinal: Longitudinal) -> None:
    assert _parsed(text).action == Action(lateral=lateral, longitudinal=longitudinal)


@pytest.mark.parametrize(
    ("text", "reason_part"),
    [
        ("turn left and turn right", "conflicting courses: turn left, turn right"),
        ("turn left or right", "conflicting courses"),
        ("go straight and then turn left", "conflicting courses"),
        ("change lanes to the left or right", "conflicting courses"),
        ("accelerate and stop", "conflicting speeds: accelerate, stop"),
        ("speed up, then slow down", "conflicting speeds"),
        ("maintain speed and brake", "conflicting speeds"),
        (f"{EGO} going straight. {EGO} driving backwards.", "backwards"),
        ("reverse out of the spot", "backwards"),
        ("change lanes", "which side"),
        ("don't go straight", "rules out going straight"),
        ("do not keep going", "rules out keeping the speed"),
    ],
)
def test_contradictions_and_ambiguity_are_unparseable(text: str, reason_part: str) -> None:
    assert reason_part in _unparseable(text).reason


@pytest.mark.parametrize(
    ("text", "reason_part"),
    [
        ("", "empty"),
        ("   \n\t", "empty"),
        ("hello world", "no speed or course phrase found in the answer"),
        ("All the above answers are wrong.", "no speed or course phrase"),
        ("right", "no speed or course phrase"),
        ("x" * (MAX_TEXT_CHARS + 1), f"over the {MAX_TEXT_CHARS} limit"),
    ],
)
def test_unparseable_inputs(text: str, reason_part: str) -> None:
    result = _unparseable(text)
    assert reason_part in result.reason
    assert result.text == text


OPTIONS = {
    "A": f"{EGO} steering to the right. {EGO} driving slowly.",
    "B": f"{EGO} slightly steering to the left. {EGO} driving fast.",
    "C": f"{EGO} going straight. {EGO} not moving.",
    "D": "All the above answers are wrong.",
}


@pytest.mark.parametrize(
    "text",
    [
        "B",
        "B.",
        " B ",
        "b",
        "(B)",
        "(b)",
        "[B]",
        "Answer: B",
        "answer: b",
        "Answer - B",
        "The answer is B",
        "The answer is B.",
        "The correct answer is (B).",
        "The final answer is B because the road curves left.",
        "Option B",
        "B. The ego vehicle is slightly steering to the left. The ego vehicle is driving fast.",
        "B) slightly steering to the left",
        "<answer>B</answer>",
    ],
)
def test_option_letter_forms(text: str) -> None:
    parsed = _parsed(text, OPTIONS)
    assert parsed.action == Action(lateral=L, longitudinal=ACC)
    assert parsed.source == "option"


def test_option_text_wins_over_the_answer_words() -> None:
    # The letter is the answer; any words after it are explanation, not the action.
    parsed = _parsed("C. Because the light is green it accelerates.", OPTIONS)
    assert parsed.action == Action(lateral=S, longitudinal=STOP)


def test_option_keys_are_normalised() -> None:
    options = {"(a)": OPTIONS["A"], "b.": OPTIONS["B"]}
    assert _parsed("A", options).action == Action(lateral=R, longitudinal=DEC)
    assert _parsed("B", options).action == Action(lateral=L, longitudinal=ACC)


def test_letter_not_among_options() -> None:
    reason = _unparseable("E", OPTIONS).reason
    assert "'E'" in reason
    assert "A, B, C, D" in reason


def test_unparseable_option_text() -> None:
    reason = _unparseable("D", OPTIONS).reason
    assert reason.startswith("option D")
    assert "no speed or course phrase" in reason


def test_letter_without_options() -> None:
    assert "no options were given" in _unparseable("B").reason
    # With no options, a letter followed by a behaviour is parsed from its words.
    assert _parsed("A. Turn left.").action == Action(lateral=L, longitudinal=KEEP)


@pytest.mark.parametrize(
    ("text", "action"),
    [
        # Words that start with a letter are not letter answers.
        ("A pedestrian is crossing, so stop.", Action(lateral=S, longitudinal=STOP)),
        ("I would slow down.", Action(lateral=S, longitudinal=DEC)),
        ("The answer is a left turn.", Action(lateral=L, longitudinal=KEEP)),
    ],
)
def test_words_are_not_letters(text: str, action: Action) -> None:
    parsed = _parsed(text, OPTIONS)
    assert parsed.action == action
    assert parsed.source == "free_text"


def test_text_answer_with_options() -> None:
    parsed = _parsed(OPTIONS["A"], OPTIONS)
    assert parsed.action == Action(lateral=R, longitudinal=DEC)
    assert parsed.source == "behaviour"


ALL_ACTIONS = [Action.from_index(i) for i in range(ACTION_COUNT)]


@pytest.mark.parametrize("action", ALL_ACTIONS, ids=lambda a: a.describe())
def test_render_round_trip(action: Action) -> None:
    text = render_behaviour(action)
    assert text.startswith("The ego vehicle is ")
    parsed = _parsed(text)
    assert parsed.action == action
    assert parsed.source == "behaviour"


@pytest.mark.parametrize("action", ALL_ACTIONS, ids=lambda a: a.describe())
def test_action_words_round_trip(action: Action) -> None:
    # Prompts and logs spell actions as Action.describe() or as enum values; a model may echo either.
    assert _parsed(action.describe()).action == action
    assert _parsed(f"{action.lateral.value}, {action.longitudinal.value}").action == action


def test_render_drivelm_wording() -> None:
    assert (
        render_behaviour(Action(lateral=S, longitudinal=DEC))
        == f"{EGO} going straight. {EGO} driving slowly."
    )
    assert render_behaviour(Action(lateral=S, longitudinal=STOP)).endswith(f"{EGO} not moving.")
    assert len(set(map(render_behaviour, ALL_ACTIONS))) == ACTION_COUNT


def test_structured_wins_over_text() -> None:
    inp = ActionInput(text="accelerate", lateral=Lateral.TURN_RIGHT, longitudinal=Longitudinal.STOP)
    result = parse_action(inp)
    assert result == ParsedAction(Action(lateral=R, longitudinal=STOP), "structured")


def test_parse_action_text_and_options() -> None:
    assert parse_action(ActionInput(text="slow down")) == ParsedAction(
        Action(lateral=S, longitudinal=DEC), "free_text"
    )
    result = parse_action(ActionInput(text="(C)", options=OPTIONS))
    assert result == ParsedAction(Action(lateral=S, longitudinal=STOP), "option")
    assert isinstance(parse_action(ActionInput(text="E", options=OPTIONS)), Unparseable)


def test_results_are_frozen() -> None:
    parsed = _parsed("stop")
    with pytest.raises(AttributeError):
        parsed.source = "option"  # type: ignore[misc]


@given(st.text())
def test_parse_text_never_raises(text: str) -> None:
    assert isinstance(parse_text(text), ParsedAction | Unparseable)


@given(st.text(max_size=50), st.dictionaries(st.text(max_size=3), st.text(max_size=80), max_size=5))
def test_parse_text_with_options_never_raises(text: str, options: dict[str, str]) -> None:
    assert isinstance(parse_text(text, options), ParsedAction | Unparseable)


_WORDS = [
    "not",
    "no",
    "left",
    "right",
    "turn",
    "lane",
    "change",
    "stop",
    "slow",
    "down",
    "driving",
    "fast",
    "speed",
    "up",
    "keep",
    "going",
    "straight",
    "and",
    "or",
    ",",
    ".",
    "to",
    "the",
    "(",
    "B",
    "answer:",
]


@settings(max_examples=200)
@given(st.lists(st.sampled_from(_WORDS), max_size=30))
def test_vocabulary_soup_never_raises(words: list[str]) -> None:
    assert isinstance(parse_text(" ".join(words), OPTIONS), ParsedAction | Unparseable)


@pytest.mark.parametrize(
    "text",
    [
        "not " * 2048,
        "steering very very " * 430,
        "change " * 1170,
        "(" * MAX_TEXT_CHARS,
        "turn" + " " * (MAX_TEXT_CHARS - 10) + "left",
        "a" * MAX_TEXT_CHARS,
        "Answer:" + " " * (MAX_TEXT_CHARS - 7),
    ],
    ids=["negators", "modifiers", "verbs", "parens", "spaces", "one-word", "answer-prefix"],
)
def test_adversarial_input_is_linear(text: str) -> None:
    # Catastrophic backtracking would take seconds to minutes here; linear scanning takes milliseconds.
    start = time.perf_counter()
    parse_text(text[:MAX_TEXT_CHARS])
    assert time.perf_counter() - start < 0.5


def test_typical_answer_is_fast() -> None:
    text = f"{EGO} slightly steering to the left. {EGO} driving slowly."
    parse_text(text)  # warm the word caches
    runs = 2000
    best = min(_time_many(text, runs) for _ in range(3))
    # The target is well under 50 us; the bound is loose so a loaded CI machine does not flake.
    assert best / runs < 500e-6


def _time_many(text: str, runs: int) -> float:
    start = time.perf_counter()
    for _ in range(runs):
        parse_text(text)
    return time.perf_counter() - start
