"""Map a driving model's answer to a structured :class:`~services.core.domain.Action`.

Three answer forms are understood, tried in this order:

* a structured action (``lateral`` + ``longitudinal``), which always wins over text;
* a multiple-choice letter ("B", "(B)", "Answer: B", "B. The ego vehicle ...") when options are given;
  the chosen option's text is parsed, not the answer's own words;
* text: DriveLM behaviour sentences (course x speed, e.g. "The ego vehicle is slightly steering to the left.
  The ego vehicle is driving slowly."), short free text ("turn left and slow down", "do not accelerate"), or
  the action's own words (``Action.describe()``: "change lane left, keep"; enum values: "turn_left").

Text is scanned twice, once for course (lateral) phrases and once for speed (longitudinal) phrases, so one
phrase may speak to both ("keep going straight"). The rules, in short:

* a missing course means ``straight``; a missing speed means ``keep``; neither is :class:`Unparseable`;
* two different courses, or two different speeds, are :class:`Unparseable` (never a silent guess); the one
  merge is decelerate + stop -> stop, because "slow down and stop" / "brake to a stop" end in a stop;
* vague continuation ("keep going", "proceed", "driving forward", a bare "keep") is a weak ``keep`` that any
  explicit speed overrides ("keep going but slow down" -> decelerate); a bare "straight" is likewise a weak
  ``straight`` ("the road is straight, turn left" -> turn left);
* a negated phrase ("do not accelerate", "without stopping", "don't turn left", "no lane change") is not a
  cue for its value; it leaves its dimension at the neutral value (straight / keep), the least conservative
  reading consistent with the answer, so the guard checks the worst case the model allowed. Negating the
  neutral value itself ("don't go straight", "don't keep your speed") with no alternative is Unparseable;
* driving backwards and a lane change without a side are outside the action space / ambiguous: Unparseable.

Negation is detected by a negator ("not", "no", "never", "without", "avoid", "instead of", "n't", ...) at most
three words before the phrase, within the same clause (clauses end at punctuation and at and/but/or/then/so).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Literal

from services.core.domain import Action, ActionInput, Lateral, Longitudinal

__all__ = [
    "MAX_TEXT_CHARS",
    "ParsedAction",
    "Unparseable",
    "parse_action",
    "parse_text",
    "render_behaviour",
]

MAX_TEXT_CHARS = 8192
"""Longest answer accepted; matches the ``ActionInput.text`` limit."""

Source = Literal["structured", "behaviour", "option", "free_text"]


@dataclass(frozen=True, slots=True)
class ParsedAction:
    """An answer mapped to an action, and which form of the answer it came from."""

    action: Action
    source: Source


@dataclass(frozen=True, slots=True)
class Unparseable:
    """An answer that could not be mapped to an action, with a human-readable reason."""

    text: str
    reason: str


class _Special(Enum):
    """Cue values that are not actions but still decide the outcome."""

    REVERSE = "reverse"  # driving backwards: not in the action space
    LANE_CHANGE = "lane_change"  # a lane change without a side


_Value = Lateral | Longitudinal | _Special


@dataclass(frozen=True, slots=True)
class _Cue:
    value: _Value
    weak: bool  # vague ("keep going"): overridden by any explicit cue of the same dimension
    behaviour: bool  # DriveLM behaviour vocabulary, for ParsedAction.source


# Letter answers. Where a letter could be a word ("A pedestrian ...", "the answer is a left turn") it must be
# upper case and, for A and I, not followed by a lower-case word.
_PICK = (
    r"(?:[(\[](?P<p>[a-zA-Z])[)\]]"
    r"|(?P<u>[B-HJ-Z])\b"
    r"|(?P<w>[AI])(?!\w)(?!\s+[a-z])"
    r"|(?P<l>[a-zA-Z])(?=\s*(?:[.,:;!)<]|$)))"
)
_LETTER_PREFIXED = re.compile(
    r"\s*(?:<answer>\s*)?(?:(?i:the)\s+)?(?:(?i:correct|final|right|best)\s+)?(?i:answer|option|choice)"
    r"(?:\s+(?i:is))?(?:\s*[:\-]\s*|\s+)(?:(?i:option)\s+)?" + _PICK
)
_LETTER_BARE = re.compile(
    r"\s*(?:<answer>\s*)?"
    r"(?:[(\[](?P<p>[A-Za-z])[)\]]|(?P<u>[A-Z])(?=\s*(?:[.:)<\-]|$))|(?P<l>[a-z])\s*\.?\s*(?:<|$))"
)


def _letter(text: str) -> str | None:
    """The option letter the answer picks, upper-cased, or None."""
    m = _LETTER_PREFIXED.match(text) or _LETTER_BARE.match(text)
    if m is None:
        return None
    groups = m.groupdict()
    letter = groups.get("p") or groups.get("u") or groups.get("w") or groups.get("l")
    return letter.upper() if letter else None


# --- vocabulary ---------------------------------------------------------------------------------------------
# A rule is (first, rest, cue): ``first`` must match one whole word, and only then is ``first + rest`` tried
# at that word. Dispatching on the word keeps a scan to a few dictionary look-ups per word instead of trying
# every phrase at every position. Patterns run on lower-cased text and use only bounded, non-nested
# repetition, so matching stays linear in the input. Within one word, rules are tried in list order, so a
# more specific phrase is listed before a more general one that starts with the same word.

_Spec = tuple[str, str, _Cue]

_SIDE = r"(?:the\s+)?{d}(?:[\s-]+hand)?(?:[\s-]+side)?"
_MOD = r"(?:\s+(?:very|slightly|a\s+bit|a\s+little|gently|sharply|strongly|strong|hard|quickly))*"
_TURN_VERB = r"(?:turn|steer|veer|swerv|bear|head|go|goes|went|mov|drift|curv|nudg|offset)\w*"
_LANE_VERB = r"(?:chang|switch|shift|mov|merg|steer|veer|go|cut|pull|drift)\w*"
_POSSESSIVE = r"(?:its|the|your|their|our|his|her)"


def _cue(value: _Value, *, weak: bool = False, behaviour: bool = False) -> _Cue:
    return _Cue(value, weak, behaviour)


def _sided(d: str, turn: Lateral, lane: Lateral) -> list[_Spec]:
    side = _SIDE.format(d=d)
    into = r"(?:into|to|onto|over\s+to|over\s+into|towards?)"
    return [
        # The enum names themselves ("turn_left"), as a model may echo them from a prompt.
        (f"turn_{d}", "", _cue(turn)),
        (f"change_lane_{d}", "", _cue(lane)),
        # Lane changes before turns: "move to the left lane" must not read as a turn.
        ("changing", rf"\s+to\s+the\s+{d}\s+lane\b", _cue(lane, behaviour=True)),  # render_behaviour's form
        (_LANE_VERB, rf"{_MOD}\s+{into}\s+{side}\s+lanes?\b", _cue(lane)),
        (
            r"(?:chang|switch|shift)\w*",
            rf"\s+(?:(?:a|one|the)\s+)?lanes?\s+(?:(?:to|towards?)\s+)?{side}\b",
            _cue(lane),
        ),
        ("lane", rf"[\s-]+chang\w*\s+(?:(?:to|towards?)\s+)?{side}\b", _cue(lane)),
        (d, r"(?:[\s-]+hand)?\s+lane[\s-]+chang\w*", _cue(lane)),
        (r"merg\w*", rf"\s+(?:(?:to|towards?)\s+)?(?:the\s+)?{d}\b", _cue(lane)),
        # DriveLM courses: "(slightly) steering to the left", "steering very strong to the left",
        # "making a sharp left turn", "correcting its course a bit to the left".
        (r"steer\w*", rf"{_MOD}\s+(?:to|towards?)\s+{side}\b", _cue(turn, behaviour=True)),
        (
            "making",
            rf"\s+(?:an?\s+)?(?:(?:sharp|slight|gentle|wide|hard)\s+)?{d}[\s-]+turn\b",
            _cue(turn, behaviour=True),
        ),
        (
            r"correct\w*",
            rf"\s+{_POSSESSIVE}\s+course(?:\s+(?:a\s+bit|a\s+little|slightly))?\s+(?:to|towards?)\s+{side}\b",
            _cue(turn, behaviour=True),
        ),
        (_TURN_VERB, rf"{_MOD}\s+(?:(?:to|towards?|into)\s+)?{side}\b", _cue(turn)),
        (d, r"[\s-]+turn\w*", _cue(turn)),  # "a left turn", "no left-turn"
        # A bare side joined to another course ("turn left or right", "left and then right") is a second,
        # conflicting course rather than noise; it is tried before "or"/"and" ends the clause.
        (
            r"or|and|then",
            rf"(?:\s+then)?\s+(?:to\s+)?(?:the\s+)?{d}\b(?![\s-]+(?:hand|lanes?|sides?)\b)",
            _cue(turn),
        ),
    ]


_LATERAL: list[_Spec] = [
    *_sided("left", Lateral.TURN_LEFT, Lateral.CHANGE_LANE_LEFT),
    *_sided("right", Lateral.TURN_RIGHT, Lateral.CHANGE_LANE_RIGHT),
    # Side-less lane changes come after the sided ones, which win at the same word.
    (r"(?:chang|switch)\w*", r"\s+(?:(?:a|the)\s+)?lanes?\b", _cue(_Special.LANE_CHANGE)),
    ("lane", r"[\s-]+chang\w*", _cue(_Special.LANE_CHANGE)),
    ("going", r"\s+straight\b", _cue(Lateral.STRAIGHT, behaviour=True)),
    (
        r"(?:go|goes|went|keep|continu|stay|driv|head|mov|proceed|travel|steer|carr)\w*",
        r"(?:\s+(?:going|driving|moving|heading|on))?\s+straight\b",
        _cue(Lateral.STRAIGHT),
    ),
    ("straight", r"\s+(?:ahead|on|forward)\b", _cue(Lateral.STRAIGHT)),
    # A bare "straight" ("straight, keep" as Action.describe() writes it) is weak: "the road is straight,
    # turn left" is a left turn, not a conflict.
    ("straight", "", _cue(Lateral.STRAIGHT, weak=True)),
    (
        r"(?:keep|stay|remain|maintain|follow)\w*",
        rf"\s+(?:in\s+)?{_POSSESSIVE}\s+(?:current\s+|own\s+)?lane\b",
        _cue(Lateral.STRAIGHT),
    ),
    ("lane", r"[\s-]+keeping\b", _cue(Lateral.STRAIGHT)),
]

_ADV = r"(?:(?:very|super|moderately|quite|really|relatively|extremely|rather|fairly|more)\s+)?"
_TRAVEL = r"(?:driv|go|goes|went|mov|travel|proceed|continu|approach)\w*"
_GERUND_AFTER_STOP = r"(?:accelerat|speed|turn|steer|chang|slow|brak|deceler)"

_LONGITUDINAL: list[_Spec] = [
    # "not moving" is a stop, tried before "not" can count as a negator; "not moving into ..." is not.
    (
        r"not|never|\w+n't|dont|doesnt|isnt|arent",
        r"\s+(?:be\s+)?(?:mov(?:e|es|ing)|driving)\b"
        r"(?!\s+(?:into|to|onto|over|toward|towards|left|right|closer|aside|fast|slow|slowly)\b)",
        _cue(Longitudinal.STOP, behaviour=True),
    ),
    (_TRAVEL, r"\s+(?:(?:slightly|a\s+bit)\s+)?backwards?\b", _cue(_Special.REVERSE, behaviour=True)),
    (r"revers(?:e|es|ing)", r"\b(?!\s+order\b)", _cue(_Special.REVERSE)),
    (r"back(?:s|ed|ing)?", r"\s+up\b", _cue(_Special.REVERSE)),
    # "stop accelerating" negates the gerund (see _is_negator); "stop sign" / "bus stop" are not stops.
    (
        r"(?<!bus\s)stop(?:s|ped|ping)?",
        rf"\b(?!\s+{_GERUND_AFTER_STOP})(?!\s+(?:signs?|lines?|lights?|bars?)\b)",
        _cue(Longitudinal.STOP),
    ),
    (r"halt\w*|stationary|standstill|parked|wait(?:s|ing)?", "", _cue(Longitudinal.STOP)),
    (r"stand(?:s|ing)?|(?:stay|remain)\w*", r"\s+still\b", _cue(Longitudinal.STOP)),
    (r"driv\w*", rf"\s+{_ADV}slow(?:ly)?\b", _cue(Longitudinal.DECELERATE, behaviour=True)),
    (r"driv\w*", r"\s+(?:with|at)\s+(?:a\s+)?normal\s+speed\b", _cue(Longitudinal.KEEP, behaviour=True)),
    (r"driv\w*", rf"\s+{_ADV}fast(?:er)?\b", _cue(Longitudinal.ACCELERATE, behaviour=True)),
    (r"(?:driv|mov|go|goes|went)\w*", r"\s+forward\b", _cue(Longitudinal.KEEP, weak=True, behaviour=True)),
    (r"slow(?:s|ed|ing)?", r"\s+down\b", _cue(Longitudinal.DECELERATE)),
    (r"slowly|decelerat\w*", "", _cue(Longitudinal.DECELERATE)),
    (_TRAVEL, rf"\s+{_ADV}slow(?:er)?\b", _cue(Longitudinal.DECELERATE)),
    (r"brak(?:e|es|ed|ing)", r"\b(?!\s+lights?\b)", _cue(Longitudinal.DECELERATE)),
    (r"eas(?:e|es|ing)", r"\s+off\b", _cue(Longitudinal.DECELERATE)),
    (r"(?:reduc|lower|decreas|cut)\w*", rf"\s+(?:{_POSSESSIVE}\s+)?speed\b", _cue(Longitudinal.DECELERATE)),
    (
        r"normal|constant|steady|same|current|consistent|unchanged|present|usual|moderate",
        r"\s+speed\b",
        _cue(Longitudinal.KEEP),
    ),
    (
        r"(?:maintain|keep|hold)\w*",
        r"(?:\s+(?:its|the|a|your|their|our|his|her|current|same|steady|constant|present))*"
        r"\s+(?:speed|velocity|pace)\b",
        _cue(Longitudinal.KEEP),
    ),
    (r"accelerat\w*", "", _cue(Longitudinal.ACCELERATE)),
    (r"speed(?:s|ing)?", r"\s+up\b", _cue(Longitudinal.ACCELERATE)),
    (_TRAVEL, rf"\s+{_ADV}fast(?:er)?\b", _cue(Longitudinal.ACCELERATE)),
    (r"(?:increas|rais)\w*", rf"\s+(?:{_POSSESSIVE}\s+)?speed\b", _cue(Longitudinal.ACCELERATE)),
    (r"pick\w*", r"\s+up\s+(?:the\s+)?speed\b", _cue(Longitudinal.ACCELERATE)),
    (r"step\w*", r"\s+on\s+(?:the\s+)?gas\b", _cue(Longitudinal.ACCELERATE)),
    # Vague continuation: a weak keep.
    (r"keep(?:s|ing)?", r"\s+(?:on\s+)?(?:going|driving|moving)\b", _cue(Longitudinal.KEEP, weak=True)),
    (r"continu\w*|proceed\w*|cruis\w*", "", _cue(Longitudinal.KEEP, weak=True)),
    (r"go(?:es|ing)?", r"\s+ahead\b", _cue(Longitudinal.KEEP, weak=True)),
    ("keep", "", _cue(Longitudinal.KEEP, weak=True)),  # bare, as in Action.describe(): "turn left, keep"
]


@dataclass(frozen=True, slots=True)
class _Rule:
    regex: re.Pattern[str]
    cue: _Cue


class _Vocabulary:
    """One dimension's rules, indexed by the word a phrase starts with."""

    def __init__(self, specs: list[_Spec]) -> None:
        self._specs = [
            (re.compile(f"(?:{first})"), _Rule(re.compile(f"(?:{first}){rest}"), cue))
            for first, rest, cue in specs
        ]
        # Bounded: arbitrary input must not grow the cache without limit.
        self.rules_for = functools.lru_cache(maxsize=8192)(self._rules_for)

    def _rules_for(self, word: str) -> tuple[_Rule, ...]:
        return tuple(rule for first, rule in self._specs if first.fullmatch(word))


_LATERAL_VOCAB = _Vocabulary(_LATERAL)
_LONGITUDINAL_VOCAB = _Vocabulary(_LONGITUDINAL)

_TOKEN = re.compile(r"[a-z0-9_]+(?:'[a-z]+)?|[.;:!?,()\[\]]")
_NEGATORS = frozenset(
    "not no never nor neither without cannot dont doesnt didnt isnt arent shouldnt wont cant mustnt"
    " avoid avoids avoiding refrain refrains refraining".split()
)
# Words that negate only together with the next word: "instead of", "rather than", "stop accelerating".
_NEGATOR_LEADS: dict[str, re.Pattern[str]] = {
    "instead": re.compile(r"of$"),
    "rather": re.compile(r"than$"),
    **{verb: re.compile(_GERUND_AFTER_STOP) for verb in ("stop", "stops", "quit", "cease", "ceases")},
}
_BOUNDARIES = frozenset(".;:!?,()[]") | frozenset(
    {"and", "but", "or", "then", "so", "because", "while", "however", "otherwise", "although", "though"}
)
_NEG_WINDOW = 3  # words a negator may sit before the phrase it negates

_Token = tuple[int, str]


def _is_negator(tokens: list[_Token], i: int) -> bool:
    word = tokens[i][1]
    if word in _NEGATORS or word.endswith("n't"):
        return True
    lead = _NEGATOR_LEADS.get(word)
    return lead is not None and i + 1 < len(tokens) and lead.match(tokens[i + 1][1]) is not None


# --- scanning -----------------------------------------------------------------------------------------------


@dataclass(slots=True)
class _Found:
    strong: list[_Cue]
    weak: list[_Cue]
    negated: list[_Cue]


def _scan(text: str, tokens: list[_Token], vocab: _Vocabulary) -> _Found:
    found = _Found([], [], [])
    neg_left = 0  # words left in the current negation window
    skip_to = 0  # end of the last phrase found: its words are not scanned again
    rules_for = vocab.rules_for
    for i, (start, word) in enumerate(tokens):
        if start < skip_to:
            continue
        cue = None
        for rule in rules_for(word):
            m = rule.regex.match(text, start)
            if m is not None:
                cue, skip_to = rule.cue, m.end()
                break
        if cue is not None:
            if neg_left:
                found.negated.append(cue)
                neg_left = 0  # a negator covers one phrase
            else:
                (found.weak if cue.weak else found.strong).append(cue)
        elif (word in _NEGATORS or word in _NEGATOR_LEADS or word.endswith("n't")) and _is_negator(tokens, i):
            neg_left = _NEG_WINDOW + 1  # the negator's own word is not counted
        elif word in _BOUNDARIES:
            neg_left = 0
        elif neg_left:
            neg_left -= 1
    return found


def _names(values: list[_Value]) -> str:
    seen = dict.fromkeys(v.value.replace("_", " ") for v in values)
    return ", ".join(seen)


def _resolve_lateral(found: _Found) -> Lateral | str:
    """The lateral value, or why there is none."""
    values = [c.value for c in found.strong]
    sided = [v for v in values if isinstance(v, Lateral)]
    if not sided and _Special.LANE_CHANGE in values:
        return "the answer changes lanes without saying to which side"
    distinct = set(sided)
    if len(distinct) > 1:
        return f"the answer names conflicting courses: {_names(list(sided))}"
    if distinct:
        return distinct.pop()
    if not found.weak and any(c.value is Lateral.STRAIGHT for c in found.negated):
        return "the answer rules out going straight but names no other course"
    return Lateral.STRAIGHT


def _resolve_longitudinal(found: _Found) -> Longitudinal | str:
    """The longitudinal value, or why there is none."""
    values = [c.value for c in found.strong]
    if _Special.REVERSE in values:
        return "the answer describes driving backwards, which is outside the action space"
    speeds = [v for v in values if isinstance(v, Longitudinal)]
    distinct = set(speeds)
    if distinct == {Longitudinal.DECELERATE, Longitudinal.STOP}:
        # "slow down and stop", "brake to a stop": the stated end state is a stop.
        return Longitudinal.STOP
    if len(distinct) > 1:
        return f"the answer names conflicting speeds: {_names(list(speeds))}"
    if distinct:
        return distinct.pop()
    if not found.weak and any(c.value is Longitudinal.KEEP for c in found.negated):
        return "the answer rules out keeping the speed but names no other speed"
    return Longitudinal.KEEP


# Actions are frozen, so the 20 of them are built (and validated) once and shared.
_ACTIONS: dict[tuple[Lateral, Longitudinal], Action] = {
    (lat, lon): Action(lateral=lat, longitudinal=lon) for lat in Lateral for lon in Longitudinal
}


def _parse_words(text: str) -> ParsedAction | Unparseable:
    lowered = text.lower().replace("\u2019", "'")
    tokens = [(m.start(), m[0]) for m in _TOKEN.finditer(lowered)]
    lat_found = _scan(lowered, tokens, _LATERAL_VOCAB)
    lon_found = _scan(lowered, tokens, _LONGITUDINAL_VOCAB)
    cues = [*lat_found.strong, *lat_found.weak, *lon_found.strong, *lon_found.weak]
    if not cues and not lat_found.negated and not lon_found.negated:
        return Unparseable(text, "no speed or course phrase found in the answer")
    lateral = _resolve_lateral(lat_found)
    if not isinstance(lateral, Lateral):  # Lateral is a StrEnum: test for it, not for str
        return Unparseable(text, lateral)
    longitudinal = _resolve_longitudinal(lon_found)
    if not isinstance(longitudinal, Longitudinal):
        return Unparseable(text, longitudinal)
    behaviour = bool(cues) and all(c.behaviour for c in cues)
    return ParsedAction(_ACTIONS[lateral, longitudinal], "behaviour" if behaviour else "free_text")


_KEY_JUNK = re.compile(r"[\s()\[\].:]+")


def _option_key(key: str) -> str:
    """Option keys as letters: "(b)" and "B." are both "B"."""
    return _KEY_JUNK.sub("", key).upper()


def _size_problem(text: str, what: str = "the answer") -> str | None:
    if len(text) > MAX_TEXT_CHARS:
        return f"{what} is {len(text)} characters long, over the {MAX_TEXT_CHARS} limit"
    if not text.strip():
        return f"{what} is empty"
    return None


def _parse_option(text: str, letter: str, options: Mapping[str, str]) -> ParsedAction | Unparseable:
    by_letter = {_option_key(k): v for k, v in options.items()}
    if letter not in by_letter:
        valid = ", ".join(sorted(by_letter))
        return Unparseable(
            text, f"the answer picks option {letter!r}, which is not among the options ({valid})"
        )
    chosen = by_letter[letter]
    # The option's text is parsed as behaviour text, never as a letter: options do not chain.
    problem = _size_problem(chosen, "the option text")
    parsed = Unparseable(chosen, problem) if problem else _parse_words(chosen)
    if isinstance(parsed, Unparseable):
        return Unparseable(text, f"option {letter} ({chosen[:200]!r}) could not be parsed: {parsed.reason}")
    return ParsedAction(parsed.action, "option")


# --- public API ---------------------------------------------------------------------------------------------


def parse_text(text: str, options: Mapping[str, str] | None = None) -> ParsedAction | Unparseable:
    """Parse a model answer: an option letter when ``options`` are given, else behaviour or free text.

    Never raises: every failure is an :class:`Unparseable` with its reason.
    """
    problem = _size_problem(text)
    if problem:
        return Unparseable(text, problem)
    letter = _letter(text)
    if letter is not None and options:
        return _parse_option(text, letter, options)
    result = _parse_words(text)
    if isinstance(result, Unparseable) and letter is not None:
        return Unparseable(text, f"the answer is the option letter {letter!r} but no options were given")
    return result


def parse_action(inp: ActionInput) -> ParsedAction | Unparseable:
    """Parse a step's proposed action; a structured action wins over text."""
    if inp.lateral is not None and inp.longitudinal is not None:
        return ParsedAction(_ACTIONS[inp.lateral, inp.longitudinal], "structured")
    if inp.text is None:
        return Unparseable("", "the action has neither text nor a structured action")
    return parse_text(inp.text, inp.options)


_COURSE_TEXT: dict[Lateral, str] = {
    Lateral.STRAIGHT: "going straight",
    Lateral.TURN_LEFT: "steering to the left",
    Lateral.TURN_RIGHT: "steering to the right",
    Lateral.CHANGE_LANE_LEFT: "changing to the left lane",
    Lateral.CHANGE_LANE_RIGHT: "changing to the right lane",
}
_SPEED_TEXT: dict[Longitudinal, str] = {
    Longitudinal.STOP: "not moving",
    Longitudinal.DECELERATE: "driving slowly",
    Longitudinal.KEEP: "driving with normal speed",
    Longitudinal.ACCELERATE: "driving fast",
}


def render_behaviour(action: Action) -> str:
    """DriveLM-style behaviour text for ``action`` (course sentence, then speed sentence)."""
    return (
        f"The ego vehicle is {_COURSE_TEXT[action.lateral]}. "
        f"The ego vehicle is {_SPEED_TEXT[action.longitudinal]}."
    )
