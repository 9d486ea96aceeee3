"""The rule language: the shipped rule set parses; errors carry file:line:col; fuzzing never crashes."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.core import action_space
from services.core.domain import Action, Lateral, Longitudinal
from services.core.errors import RuleError
from services.logic.engine import load_rules
from services.logic.rules import PredicateLit, QueryLit, ZLit, parse_rules
from services.logic.settings import DEFAULT_RULES, LogicSettings

HEADER = 'constraint stop_for_red hard : Stop v Decelerate "Red light detected."\n'


def test_default_rules_parse_and_cover_the_required_hazards() -> None:
    rules = load_rules(DEFAULT_RULES)
    names = {c.name for c in rules.constraints}
    assert {"stop_for_red", "stop_at_stop_sign", "yield_to_vru"} <= names
    assert {"no_lane_change_left", "no_lane_change_right", "yield_to_crossing", "slow_for_vru"} <= names
    # Gaps to other participants: the RSS physics constraints, one per longitudinal action found unsafe.
    assert {"rss_no_accelerate", "rss_brake", "rss_stop"} <= names
    # ... and where a lane change escapes the gap sideways, braking or that lane change.
    assert {"rss_brake_or_left", "rss_brake_or_right", "rss_brake_or_change"} <= names
    texts = " ".join(f.text for f in rules.formulas)
    for needle in ("Solid_Red_Light", "Stop_Sign", "Vru", "Cutting_In", "!Seen", "Z@-1"):
        assert needle in texts
    for needle in (
        "Object_Unsafe_Accelerate => rss_no_accelerate",
        "Object_Unsafe_Keep ^ !Object_Escape_Left ^ !Object_Escape_Right => rss_brake",
        "Object_Unsafe_Keep ^ Object_Escape_Left ^ !Object_Escape_Right => rss_brake_or_left",
        "Object_Unsafe_Decelerate => rss_stop",
        "Object_Unsafe_Lane_Change_Left => no_lane_change_left",
        "Object_Unsafe_Lane_Change_Right => no_lane_change_right",
    ):
        assert needle in texts
    # Junctions: participants on (or entering) the ego's path, and the ego committed inside the junction.
    for needle in ("Vru_Conflict", "Vehicle_Conflict", "Near_Path", "In_Path", "Ego_In_Junction"):
        assert needle in texts


def test_constraint_declaration_allowed_set() -> None:
    rules = parse_rules(HEADER + 'constraint no_cll soft 0.7 : !Change_Lane_Left "Left lane busy."\n')
    red, cll = rules.constraints
    assert red.hard and red.threshold is None
    allowed = {(a.lateral, a.longitudinal) for a in action_space.actions_in(red.allowed_mask)}
    assert allowed == {(lat, lon) for lat in Lateral for lon in (Longitudinal.STOP, Longitudinal.DECELERATE)}
    assert not cll.hard and cll.threshold == 0.7
    assert not action_space.allows(cll.allowed_mask, Action(lateral="change_lane_left", longitudinal="keep"))
    assert len(action_space.actions_in(cll.allowed_mask)) == 16


def test_formula_forms() -> None:
    rules = parse_rules(
        HEADER
        + "Solid_Red_Light => stop_for_red.\n"
        + "2.0  Z@-1(z) => Zhat(z)\n"
        + "-1.5 Zhat(z)\n"
        + "3.0  Front_Vru_Crossing@* ^ !Seen => stop_for_red  // trailing comment\n"
        + "# a comment line\n"
        + "inf Zhat(stop_for_red) => stop_for_red\n"
    )
    horn, persist, prior, vanished, coupling = rules.formulas
    assert horn.hard and horn.is_horn and horn.head == QueryLit("stop_for_red", False, horn.head.col)
    assert persist.weight == 2.0 and isinstance(persist.body[0], ZLit) and persist.body[0].lag == -1
    assert prior.head is None and prior.weight == -1.5
    lit0, lit1 = vanished.body
    assert isinstance(lit0, PredicateLit) and lit0.lag == "*" and lit0.kind == "target"
    assert isinstance(lit1, PredicateLit) and lit1.kind == "seen" and lit1.negated
    assert not vanished.is_horn
    assert math.isinf(coupling.weight)


@pytest.mark.parametrize(
    ("text", "line", "col", "fragment"),
    [
        (HEADER + "Solid_Red_Lite => stop_for_red.\n", 2, 1, "unknown predicate 'Solid_Red_Lite'"),
        (HEADER + "Solid_Red_Light => stop_for_rad.\n", 2, 20, "unknown constraint 'stop_for_rad'"),
        (HEADER + "Solid_Red_Light => stop_for_red\n", 2, 1, "needs a weight"),
        (HEADER + "2.0 Solid_Red_Light => stop_for_red.\n", 2, 1, "takes no weight"),
        (HEADER + "Solid_Red_Light => !stop_for_red.\n", 2, 1, "never force it off"),
        (HEADER + "1.0 Accelerate => stop_for_red\n", 2, 5, "belongs in a constraint declaration"),
        (HEADER + "1.0 Solid_Red_Light@2 => stop_for_red\n", 2, 21, "lags count back"),
        (HEADER + "1.0 Z@-1(nope) => stop_for_red\n", 2, 10, "unknown constraint 'nope'"),
        (HEADER + "1.0 Solid_Red_Light => Solid_Red_Light\n", 2, 24, "must be a constraint"),
        (HEADER + "1.0 !Front_Vru_Exists => stop_for_red\n", 2, 5, "needs a positive target predicate"),
        (HEADER + "1.0 Solid_Red_Light $ => stop_for_red\n", 2, 21, "unexpected character '$'"),
        (HEADER + 'constraint g hard : Accelerate "Go."\n', 2, 12, "at least two characters"),
        (HEADER + 'constraint must_go hard : Accelerate "Go."\n', 2, 1, "cannot all hold at once"),
        (HEADER + 'constraint stop_for_red hard : Stop "x"\n', 2, 12, "declared twice"),
        (HEADER + 'constraint nothing hard : Stop ^ Accelerate "x"\n', 2, 27, "allows no action"),
    ],
)
def test_errors_name_file_line_and_column(text: str, line: int, col: int, fragment: str) -> None:
    with pytest.raises(RuleError) as info:
        parse_rules(text, source="my.mln")
    err = info.value
    assert fragment in err.message
    assert err.message.startswith(f"my.mln:{line}:{col}: "), err.message
    assert (err.line, err.col) == (line, col)


def test_typos_get_suggestions() -> None:
    with pytest.raises(RuleError, match="did you mean 'solid_red_light'"):
        parse_rules(HEADER + "Solid_Red_Lihgt => stop_for_red.\n")


def test_rule_file_size_limit(tmp_path: object) -> None:
    from pathlib import Path

    from services.core.errors import TooLarge

    path = Path(str(tmp_path)) / "big.mln"
    path.write_text(HEADER + "// padding\n" * 200)
    with pytest.raises(TooLarge, match="rule file limit"):
        load_rules(path, LogicSettings(max_rules_bytes=1000))
    with pytest.raises(RuleError, match="cannot read"):
        load_rules(Path(str(tmp_path)) / "missing.mln")


_PIECES = [
    "constraint",
    "hard",
    "soft",
    ":",
    "Stop",
    "v",
    "^",
    "!",
    "=>",
    ".",
    "@-1",
    "@*",
    "Z@-1(z)",
    "Zhat(",
    ")",
    "(",
    "stop_for_red",
    "Solid_Red_Light",
    "Front_Vru_Crossing",
    "2.5",
    "-inf",
    "inf",
    '"why"',
    "z",
    "\n",
    " ",
    "//",
    "#",
    "@",
    "nan",
]


@settings(max_examples=400, deadline=None)
@given(st.lists(st.sampled_from(_PIECES), max_size=40), st.text(max_size=30))
def test_fuzzed_rule_files_either_parse_or_raise_rule_error(pieces: list[str], noise: str) -> None:
    text = HEADER + " ".join(pieces) + noise
    try:
        parse_rules(text)
    except RuleError as err:
        assert err.line >= 1 and err.col >= 0


def test_the_version_is_the_file_content_hash(tmp_path: Path) -> None:
    data = DEFAULT_RULES.read_bytes()
    default = load_rules(DEFAULT_RULES)
    assert default.version == hashlib.sha256(data).hexdigest()[:16]  # what `sha256sum | cut -c1-16` prints
    crlf = tmp_path / "crlf.mln"
    crlf.write_bytes(data.replace(b"\n", b"\r\n"))  # hashed as stored, not after newline translation
    assert load_rules(crlf).version == hashlib.sha256(crlf.read_bytes()).hexdigest()[:16] != default.version
    edited = tmp_path / "edited.mln"
    edited.write_bytes(data + b"\n// a comment is content too\n")
    assert load_rules(edited).version not in ("", default.version)
    assert parse_rules(data.decode()).version == default.version
