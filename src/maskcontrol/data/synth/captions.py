"""HumanML3D-style captions for synthesized motion programs, with spaCy-like `word/POS` tokens.

A caption is built from phrase templates in which the verbs that agree with the subject are marked `<verb>`
(base form). `inflect` turns them into the 3rd person ("walks") or the gerund ("walking") and fills `{poss}`
(his / her / their / the). Tokens follow HumanML3D's `text_process.py`: non-alphabetic tokens are dropped,
nouns and verbs are lemmatised (except the word 'left'), every other word is kept as written, and each gets a
coarse universal POS tag. spaCy is not available, so a small lexicon covering the template vocabulary plus a
few context rules plays its part (`tag`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from maskcontrol.data.synth.programs import Action, Program, Segment
from maskcontrol.motion import skeleton as sk

# ------------------------------------------------------------------------------------------------------------
# Lexicon and tagger

_WORDS: dict[str, str] = {}  # surface -> POS
_LEMMAS: dict[str, str] = {}  # surface -> lemma (nouns, fixed-form verbs)


def _add(pos: str, words: str) -> None:
    for entry in words.split():
        surface, _, lemma = entry.partition(":")
        _WORDS[surface] = pos
        if lemma:
            _LEMMAS[surface] = lemma


_add("DET", "a an the his her their both each another this that all every")
_add("PRON", "someone something he she they it himself herself themselves somebody")
_add(
    "NOUN",
    "person man woman human figure individual hand hands:hand arm arms:arm leg legs:leg foot feet:foot head "
    "circle curve zigzag direction side sides:side ground floor chair seat time times:time step steps:step "
    "squat squats:squat jump jumps:jump kick kicks:kick punch punches:punch cup ball toes:toe knees:knee "
    "hips:hip waist air place path line pattern motion front degrees:degree weight fist fists:fist mouth "
    "chest body shoulder shoulders:shoulder stance pace way turn spot position object moment hello shape",
)
_add(
    "ADV",
    "forward forwards backward backwards back slowly quickly briskly fast leisurely casually straight ahead "
    "sideways away again then finally first twice once slightly still together repeatedly gently overhead "
    "clockwise counterclockwise also high low quickly fully upward around briefly steadily deeply wide",
)
_add("ADJ", "slow quick brisk full small little few several short long opposite original deep single")
_add(
    "ADP", "in on with to at of from into over before after along across toward towards above behind for like"
)
_add("CCONJ", "and or but")
_add("SCONJ", "while as")
_add("AUX", "is are")
_add("NUM", "one two three four five six seven eight nine ninety")
_add("PART", "not")
# Verbs that appear in fixed forms inside templates (not inflected with the subject).
_add(
    "VERB",
    "bends:bend weaving:weave alternating:alternate throwing:throw sitting:sit standing:stand "
    "crossed:cross extended:extend pick:pick curving:curve walking:walk raised:raise face:face",
)
_add("NOUN", "crouch stretch")
_add("ADJ", "idle same")
_add("DET", "some")
# Words of single templates.
_add("DET", "its")
_add("ADJ", "other")
_add("ADV", "almost")
_add("VERB", "turning:turn")
_add("NOUN", "half")
_add("ADJ", "light")
_add("ADV", "there")
_add("ADV", "overhand upward")
_add("NOUN", "drink")
_add("ADP", "toward")

# Nouns that make a preceding 'left' / 'right' an adjective.
_SIDE_NOUNS = {
    "hand",
    "hands",
    "arm",
    "arms",
    "leg",
    "legs",
    "foot",
    "feet",
    "side",
    "fist",
    "punch",
    "turn",
    "shoulder",
}
_PARTICLES = {"up", "down", "out", "over"}
_DOUBLED = {
    "run",
    "jog",
    "hop",
    "step",
    "sit",
    "stop",
    "clap",
    "squat",
    "spin",
    "get",
    "put",
    "sidestep",
    "zigzag",
    "skip",
    "drop",
    "swim",
}


def third_person(verb: str) -> str:
    """walk -> walks, punch -> punches, hurry -> hurries, do -> does."""
    if verb in ("do", "go"):
        return verb + "es"
    if verb == "have":
        return "has"
    if re.search(r"(s|sh|ch|x|z)$", verb):
        return verb + "es"
    if re.search(r"[^aeiou]y$", verb):
        return verb[:-1] + "ies"
    return verb + "s"


def gerund(verb: str) -> str:
    """walk -> walking, wave -> waving, run -> running, lie -> lying."""
    if verb in _DOUBLED:
        return verb + verb[-1] + "ing"
    if verb.endswith("ie"):
        return verb[:-2] + "ying"
    if verb.endswith("e") and not verb.endswith("ee") and verb != "be":
        return verb[:-1] + "ing"
    return verb + "ing"


def tag(words: Sequence[str], verbs: Sequence[str | None]) -> list[tuple[str, str]]:
    """(token, POS) for alphabetic words, HumanML3D style.

    words: the caption's words in order (punctuation removed); verbs: for each word, its lemma if it is an
    inflected verb of the template, else None. Raises KeyError for a word outside the lexicon.
    """
    out: list[tuple[str, str]] = []
    lowered = [w.lower() for w in words]
    for i, (word, lemma) in enumerate(zip(words, verbs, strict=True)):
        if not word.isalpha():
            continue
        low = lowered[i]
        previous = lowered[i - 1] if i > 0 else ""
        following = lowered[i + 1] if i + 1 < len(words) else ""
        if lemma is not None:
            out.append((lemma, "VERB"))
            continue
        if low in ("left", "right"):
            if following in _SIDE_NOUNS:
                pos = "ADJ"
            elif previous in ("the", "his", "her", "their", "its"):
                pos = "NOUN"
            else:
                pos = "ADV"
            out.append((word, pos))
            continue
        if low in _PARTICLES:
            out.append((word, "ADP" if (i > 0 and verbs[i - 1] is not None) else "ADV"))
            continue
        verb_follows = i + 1 < len(words) and (verbs[i + 1] is not None or _WORDS.get(following) == "VERB")
        if low == "to" and verb_follows:
            out.append((word, "PART"))
            continue
        if low == "around":
            out.append((word, "ADP" if _WORDS.get(following) == "DET" else "ADV"))
            continue
        pos = _WORDS[low]
        if pos in ("NOUN", "VERB"):
            out.append((_LEMMAS.get(low, low), pos))
        else:
            out.append((word, pos))
    return out


# ------------------------------------------------------------------------------------------------------------
# Rendering templates

_VERB = re.compile(r"<([a-z]+)>")


@dataclass(frozen=True)
class Subject:
    words: str  # "a person"
    possessive: str  # "his"


SUBJECTS = (
    Subject("a person", "their"),
    Subject("a person", "his"),
    Subject("a person", "the"),
    Subject("a man", "his"),
    Subject("the man", "his"),
    Subject("a woman", "her"),
    Subject("the woman", "her"),
    Subject("someone", "their"),
    Subject("someone", "his"),
    Subject("the person", "their"),
    Subject("a human", "the"),
    Subject("a figure", "its"),
    Subject("the figure", "its"),
)


def inflect(template: str, form: str, possessive: str) -> str:
    """Fill a template: `form` is "3sg", "ing" or "base"; `{poss}` becomes the possessive."""

    def verb(match: re.Match[str]) -> str:
        lemma = match.group(1)
        return {"3sg": third_person, "ing": gerund, "base": str}[form](lemma)

    text = template.replace("{poss}", possessive)
    return _VERB.sub(verb, text)


def _marked_words(template: str, possessive: str, form: str) -> tuple[list[str], list[str | None]]:
    """The words of an inflected template and, for each, the verb lemma if it was a `<verb>`."""
    words: list[str] = []
    lemmas: list[str | None] = []
    for raw in template.replace("{poss}", possessive).replace(",", " , ").split():
        match = _VERB.fullmatch(raw)
        if match:
            words.append(inflect(raw, form, possessive))
            lemmas.append(match.group(1))
        else:
            words.append(raw)
            lemmas.append(None)
    return words, lemmas


@dataclass(frozen=True)
class CaptionLine:
    """One line of a HumanML3D text file."""

    text: str
    tokens: tuple[str, ...]  # `word/POS`
    start: float = 0.0  # seconds; 0.0 and 0.0: the whole clip
    end: float = 0.0

    def line(self) -> str:
        return f"{self.text}#{' '.join(self.tokens)}#{_time(self.start)}#{_time(self.end)}"


def _time(seconds: float) -> str:
    """HumanML3D writes times like 0.0, 3.5, 4.25; int(t * 20) must give back the frame."""
    text = f"{seconds:.2f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def build_line(
    parts: Sequence[tuple[str, str]],
    possessive: str,
    start: float = 0.0,
    end: float = 0.0,
    capitalise: bool = False,
    period: bool = False,
) -> CaptionLine:
    """A caption from (template, form) parts joined by spaces; tokens from the tagger."""
    words: list[str] = []
    lemmas: list[str | None] = []
    for template, form in parts:
        part_words, part_lemmas = _marked_words(template, possessive, form)
        words += part_words
        lemmas += part_lemmas
    text = " ".join(words).replace(" ,", ",")
    if capitalise:
        text = text[0].upper() + text[1:]
        words[0] = words[0][0].upper() + words[0][1:]
    if period:
        text += "."
    tokens = tuple(f"{word}/{pos}" for word, pos in tag(words, lemmas))
    return CaptionLine(text, tokens, start, end)


# ------------------------------------------------------------------------------------------------------------
# Phrases for each action

_NUMBERS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight"}


def _times_phrase(count: int) -> str:
    return {1: "once", 2: "twice"}.get(count, f"{_NUMBERS.get(count, 'several')} times")


def _side(value: object) -> str:
    if isinstance(value, str):
        return value
    return "left" if float(value) > 0 else "right"  # type: ignore[arg-type]


def _turn_phrases(angle: float, in_place: bool) -> list[str]:
    direction = "left" if angle > 0 else "right"
    degrees = abs(math.degrees(angle))
    place = [" in place", " on the spot", ""] if in_place else [""]
    if degrees < 65:
        core = [
            f"<turn> slightly to the {direction}",
            f"<turn> a little to the {direction}",
            f"<turn> slightly {direction}",
        ]
    elif degrees < 125:
        core = [
            f"<turn> {direction}",
            f"<turn> to the {direction}",
            f"<make> a {direction} turn",
            f"<turn> to {{poss}} {direction}",
        ]
        if 80 <= degrees <= 100:
            core.append(f"<turn> ninety degrees to the {direction}")
    elif degrees < 225:
        core = [
            "<turn> around",
            f"<turn> around to the {direction}",
            "<turn> to face the opposite direction",
            "<turn> back the other way",
        ]
    elif degrees < 300:
        core = [f"<turn> {direction} almost all the way around", f"<turn> a long way to the {direction}"]
    else:
        core = [
            "<spin> around in a full circle",
            f"<turn> all the way around to the {direction}",
            f"<make> a full turn to the {direction}",
            "<spin> around once",
        ]
    return [c + p for c in core for p in place[:2]] if in_place else core


def _walk_verbs(speed: float) -> list[tuple[str, str]]:
    """(verb, manner) pairs for a walk at this speed."""
    if speed < 1.0:
        return [
            ("<walk>", "slowly"),
            ("<stroll>", ""),
            ("<walk>", "at a slow pace"),
            ("<amble>", ""),
            ("<walk>", "leisurely"),
        ]
    if speed > 1.45:
        return [
            ("<walk>", "quickly"),
            ("<walk>", "briskly"),
            ("<walk>", "at a fast pace"),
            ("<hurry>", ""),
            ("<walk>", "fast"),
        ]
    return [("<walk>", ""), ("<walk>", ""), ("<walk>", ""), ("<move>", "")]


def _path_phrases(verbs: list[tuple[str, str]], action: Action) -> list[str]:
    """Verb + path (+ manner: one-word manners may go before the path, longer ones after it)."""
    path = action.get("path", "straight")
    angle = float(action.get("angle", 0.0))
    direction = "left" if angle > 0 else "right"
    clock = "counterclockwise" if angle > 0 else "clockwise"
    if path == "curve":
        routes = [
            f"in a curve to the {direction}",
            f"forward while curving to the {direction}",
            f"along a path that bends to the {direction}",
            f"and <curve> to the {direction}",
        ]
    elif path == "circle":
        routes = [
            "in a circle",
            "around in a circle",
            f"in a {clock} circle",
            f"in a circle to the {direction}",
            "in a full circle",
        ]
    elif path == "zigzag":
        routes = ["in a zigzag", "forward in a zigzag pattern", "forward, weaving left and right"]
    else:
        routes = ["forward", "straight ahead", "forward in a straight line", "ahead", "straight"]
    out = []
    for verb, manner in verbs:
        for route in routes:
            if not manner:
                out.append(f"{verb} {route}")
            elif " " in manner or route.startswith("and") or "," in route:
                out.append(
                    f"{verb} {manner} {route}"
                    if route.startswith("and") or "," in route
                    else f"{verb} {route} {manner}"
                )
            else:
                out += [f"{verb} {manner} {route}", f"{verb} {route} {manner}"]
    if path == "zigzag":
        out.append("<zigzag> forward")
    return out


def action_phrases(action: Action) -> list[str]:
    """Phrase templates (verbs marked) that describe one action."""
    kind = action.kind
    count = int(action.get("count", 1))
    if kind == "walk":
        return _path_phrases(_walk_verbs(float(action.get("speed", 1.2))), action)
    if kind == "jog":
        return _path_phrases(
            [("<jog>", ""), ("<jog>", ""), ("<run>", "slowly"), ("<run>", "at a light pace")], action
        )
    if kind == "run":
        verbs = [("<run>", ""), ("<run>", "fast"), ("<run>", "quickly")]
        if action.get("speed", 4) > 4.2:
            verbs.append(("<sprint>", ""))
        return _path_phrases(verbs, action)
    if kind == "walk_backward":
        slow = float(action.get("speed", 0.7)) < 0.6
        return [
            "<walk> backward",
            "<walk> backwards",
            "<step> backward",
            "<move> backwards",
            "<take> a few steps back",
            "<walk> back",
        ] + (["<walk> slowly backwards", "<step> back slowly"] if slow else [])
    if kind == "sidestep":
        d = _side(action.get("side", 1.0))
        return [
            f"<sidestep> to the {d}",
            f"<step> sideways to the {d}",
            f"<shuffle> to the {d}",
            f"<move> sideways to the {d}",
            f"<take> side steps to the {d}",
            f"<step> to the {d}",
        ]
    if kind == "turn_in_place":
        return _turn_phrases(float(action.get("angle", 0.0)), True)
    if kind == "walk_turn":
        base = _turn_phrases(float(action.get("angle", 0.0)), False)
        return base + [p + " while walking" for p in base[:2]]
    if kind == "stand":
        pose = action.get("pose", "idle")
        if pose == "look":
            first = _side(action.get("first_side", 1.0))
            other = "right" if first == "left" else "left"
            return [
                "<look> around",
                f"<look> to the {first} and then to the {other}",
                "<stand> and <look> around",
                f"<turn> {'{poss}'} head to the {first} and {other}",
            ]
        if pose == "hips":
            return [
                "<stand> with {poss} hands on {poss} hips",
                "<put> {poss} hands on {poss} hips",
                "<rest> {poss} hands on {poss} hips",
            ]
        if pose == "crossed":
            return ["<cross> {poss} arms", "<stand> with {poss} arms crossed", "<fold> {poss} arms"]
        return [
            "<stand> still",
            "<stand> in place",
            "<stand> idle",
            "<stay> still",
            "<stand> there",
            "<stand> and <wait>",
            "<shift> {poss} weight while standing",
        ]
    if kind == "squat":
        n = _times_phrase(count)
        base = (
            ["<squat> down", "<squat>", "<do> a squat", "<squat> down and <stand> back up"]
            if count == 1
            else [
                f"<squat> {n}",
                f"<do> {_NUMBERS[count]} squats",
                f"<squat> down and up {n}",
                "<do> some squats",
            ]
        )
        if action.get("arms") == "forward":
            base += [b + " with {poss} arms extended" for b in base[:2]]
        return base
    if kind == "crouch":
        if action.get("stay_down", False):
            return [
                "<crouch> down",
                "<crouch> low",
                "<get> into a crouch",
                "<squat> down low and <stay> there",
            ]
        return [
            "<crouch> down and then <stand> back up",
            "<crouch> and <rise> again",
            "<squat> down low and <get> back up",
            "<crouch> down for a moment",
        ]
    if kind == "sit":
        mode = action.get("mode", "down_up")
        if mode == "down":
            return ["<sit> down", "<sit> down on a chair", "<take> a seat", "<sit> down on something"]
        if mode == "up":
            return ["<stand> up", "<get> up from a chair", "<rise> from a seat", "<stand> up from sitting"]
        return [
            "<sit> down and then <stand> back up",
            "<sit> on a chair and <get> up again",
            "<sit> down for a moment before standing up",
            "<take> a seat and then <stand> up",
        ]
    if kind == "bend":
        if action.get("variant") == "pick_up":
            return [
                "<pick> something up from the ground",
                "<bend> down to pick something up",
                "<reach> down to the floor",
                "<bend> down and <pick> up an object",
                "<pick> up something from the floor",
            ]
        return [
            "<bend> over",
            "<bend> forward",
            "<bend> down",
            "<bend> at the waist",
            "<lean> forward deeply",
            "<bend> over and then <straighten> up",
        ]
    if kind == "kick":
        d = _side(action.get("side", "left"))
        n = _times_phrase(count)
        out = [
            f"<kick> with {{poss}} {d} leg",
            f"<kick> forward with the {d} foot",
            f"<do> a front kick with {{poss}} {d} leg",
            f"<kick> {{poss}} {d} leg out",
            f"<kick> something with {{poss}} {d} foot",
        ]
        if count > 1:
            out = [
                f"<kick> {n} with {{poss}} {d} leg",
                f"<kick> {n} with the {d} foot",
                f"<do> {_NUMBERS[count]} kicks with the {d} leg",
            ]
        return out
    if kind == "jump":
        distance = float(action.get("distance", 0.0))
        angle = float(action.get("angle", 0.0))
        n = _times_phrase(count)
        if abs(angle) > 1.0:
            d = "left" if angle > 0 else "right"
            if abs(angle) > 2.4:
                return [
                    "<jump> and <turn> around in the air",
                    "<jump> up and <turn> around",
                    "<do> a half turn in the air",
                    f"<jump> and <spin> around to the {d}",
                ]
            return [
                f"<jump> and <turn> to the {d} in the air",
                f"<jump> up and <turn> {d}",
                f"<jump> while turning to the {d}",
            ]
        if distance > 0.15:
            out = ["<jump> forward", "<leap> forward", "<hop> forward with both feet", "<jump> ahead"]
            return (
                out
                if count == 1
                else [
                    f"<jump> forward {n}",
                    f"<do> {_NUMBERS[count]} jumps forward",
                    "<jump> forward repeatedly",
                    f"<leap> forward {n}",
                ]
            )
        out = ["<jump> in place", "<jump> up", "<jump> straight up", "<do> a jump"]
        return (
            out
            if count == 1
            else [
                "<jump> up and down",
                f"<jump> {n}",
                f"<jump> in place {n}",
                f"<do> {_NUMBERS[count]} jumps",
                "<jump> up and down repeatedly",
            ]
        )
    if kind == "hop":
        d = _side(action.get("side", "left"))
        forward = float(action.get("distance", 0.0)) > 0.08
        where = " forward" if forward else ""
        return [
            f"<hop>{where} on {{poss}} {d} leg",
            f"<hop>{where} on one foot",
            f"<jump>{where} on the {d} leg",
            f"<hop> {_times_phrase(count)} on the {d} foot",
            f"<stand> on the {d} leg and <hop>{where}",
            f"<hop>{where} on one leg",
        ]
    return _arm_phrases(action)


def _arm_phrases(action: Action) -> list[str]:
    """Phrase templates of an arm action, its hand and repetition words filled in (`{poss}` stays)."""
    hand = action.get("hand", "right")
    count = int(action.get("count", 1))
    templates = _arm_templates(action.kind, hand, count, action.get("variant", ""))
    words = {"hand": hand, "n": _times_phrase(count), "number": _NUMBERS.get(count, "several")}
    return [template.format(poss="{poss}", **words) for template in templates]


def _arm_templates(kind: str, hand: str, count: int, variant: str) -> list[str]:
    """Templates of an arm action with `{hand}` (left / right), `{n}` ("twice", "three times", ...) and
    `{number}` ("two", "three", ...) slots besides `{poss}`."""
    both = hand == "both"
    if kind == "wave":
        if both:
            return [
                "<wave> with both hands",
                "<wave> both arms",
                "<wave> both hands in the air",
                "<wave> with both arms above {poss} head",
            ]
        if variant == "high":
            return [
                "<wave> {poss} {hand} arm above {poss} head",
                "<wave> high with the {hand} hand",
                "<wave> with {poss} {hand} hand raised high",
            ]
        return [
            "<wave> with {poss} {hand} hand",
            "<wave> {poss} {hand} hand",
            "<wave> hello with the {hand} hand",
            "<raise> {poss} {hand} hand and <wave>",
            "<wave> the {hand} hand",
            "<wave> {poss} {hand} arm",
        ]
    if kind == "raise":
        if variant == "forward":
            if both:
                return [
                    "<raise> both arms in front of {poss} body",
                    "<hold> {poss} arms out in front",
                    "<raise> both arms forward",
                    "<lift> both arms to the front",
                ]
            return [
                "<raise> {poss} {hand} arm in front",
                "<hold> {poss} {hand} arm out in front",
                "<stretch> {poss} {hand} arm forward",
                "<raise> the {hand} arm forward",
            ]
        if variant == "side":
            if both:
                return [
                    "<hold> {poss} arms out to the sides",
                    "<raise> both arms out to the sides",
                    "<lift> both arms sideways",
                    "<spread> {poss} arms out",
                ]
            return [
                "<raise> {poss} {hand} arm out to the side",
                "<lift> the {hand} arm sideways",
                "<hold> {poss} {hand} arm out to the side",
            ]
        if both:
            return [
                "<raise> both arms",
                "<raise> both hands above {poss} head",
                "<put> both arms up",
                "<lift> {poss} arms in the air",
                "<raise> both arms up high",
            ]
        return [
            "<raise> {poss} {hand} arm",
            "<raise> {poss} {hand} hand up",
            "<lift> {poss} {hand} arm above {poss} head",
            "<put> {poss} {hand} hand up",
            "<raise> the {hand} hand in the air",
        ]
    if kind == "clap":
        if variant == "above":
            return [
                "<clap> above {poss} head",
                "<clap> {poss} hands over {poss} head",
                "<clap> {n} above {poss} head",
            ]
        return [
            "<clap>",
            "<clap> {poss} hands",
            "<clap> {n}",
            "<clap> {poss} hands {n}",
            "<clap> repeatedly",
            "<clap> {poss} hands together",
        ]
    if kind == "punch":
        if both:
            return [
                "<punch> with both hands",
                "<throw> punches",
                "<box>",
                "<punch> the air",
                "<throw> several punches",
                "<punch> forward alternating hands",
                "<punch> with both fists",
            ]
        if count == 1:
            return [
                "<punch> with {poss} {hand} hand",
                "<throw> a {hand} punch",
                "<punch> forward with the {hand} fist",
                "<punch> with the {hand} arm",
            ]
        return [
            "<punch> {n} with {poss} {hand} hand",
            "<throw> {number} {hand} punches",
            "<punch> forward with the {hand} fist {n}",
            "<punch> repeatedly with the {hand} hand",
        ]
    if kind == "reach":
        if variant == "up":
            return [
                "<reach> up with {poss} {hand} hand",
                "<reach> for something above with the {hand} hand",
                "<stretch> {poss} {hand} arm up",
                "<reach> upward with the {hand} arm",
            ]
        if variant == "side":
            return [
                "<reach> out to the {hand} with {poss} {hand} hand",
                "<reach> to the {hand} side",
                "<stretch> {poss} {hand} arm out to the side",
            ]
        if variant == "down":
            return [
                "<reach> down with {poss} {hand} hand",
                "<bend> down and <reach> with the {hand} hand",
                "<reach> toward the ground with {poss} {hand} hand",
            ]
        return [
            "<reach> forward with {poss} {hand} hand",
            "<reach> out with the {hand} arm",
            "<extend> {poss} {hand} arm forward",
            "<reach> for something in front with the {hand} hand",
        ]
    if kind == "stretch":
        if variant == "out":
            return [
                "<stretch> {poss} arms out to the sides",
                "<spread> {poss} arms wide and <stretch>",
                "<stretch> both arms out",
            ]
        if variant == "up":
            return [
                "<stretch> {poss} arms up",
                "<reach> both arms up and <stretch>",
                "<stretch> upward",
                "<stretch> both arms above {poss} head",
            ]
        return [
            "<stretch> {poss} arms above {poss} head and <lean> to the sides",
            "<do> a side stretch",
            "<stretch> to both sides",
            "<lean> from side to side with {poss} arms up",
        ]
    if kind == "drink":
        return [
            "<drink> from a cup with {poss} {hand} hand",
            "<take> a drink with the {hand} hand",
            "<bring> {poss} {hand} hand to {poss} mouth",
            "<drink> something with {poss} {hand} hand",
        ]
    if kind == "throw":
        return [
            "<throw> something with {poss} {hand} hand",
            "<throw> a ball with the {hand} arm",
            "<throw> an object overhand with {poss} {hand} hand",
            "<make> a throwing motion with the {hand} arm",
        ]
    raise ValueError(f"no phrases for action kind {kind!r}")


# ------------------------------------------------------------------------------------------------------------
# Whole captions

_JOIN_2 = (
    ("{a}, then {b}", "3sg", "3sg"),
    ("{a} and then {b}", "3sg", "3sg"),
    ("{a} before {b}", "3sg", "ing"),
    ("{a}, and then {b}", "3sg", "3sg"),
    ("first {a}, then {b}", "3sg", "3sg"),
    ("{a} and {b}", "3sg", "3sg"),
    ("{a}, after that {b}", "3sg", "3sg"),
)
_JOIN_3 = (
    ("{a}, {b}, and then {c}", "3sg", "3sg", "3sg"),
    ("{a}, then {b}, then {c}", "3sg", "3sg", "3sg"),
    ("first {a}, then {b} and finally {c}", "3sg", "3sg", "3sg"),
    ("{a} and {b} before {c}", "3sg", "3sg", "ing"),
    ("{a}, {b} and {c}", "3sg", "3sg", "3sg"),
)
_JOIN_4 = (
    ("{a}, {b}, {c} and then {d}", "3sg", "3sg", "3sg", "3sg"),
    ("{a}, then {b}, then {c}, and finally {d}", "3sg", "3sg", "3sg", "3sg"),
    ("first {a}, {b}, then {c} and {d}", "3sg", "3sg", "3sg", "3sg"),
)
_OVERLAY = (  # (pattern, form of a (the body action), form of b (the arm action))
    ("{a} while {b}", "3sg", "ing"),
    ("{b} while {a}", "ing", "3sg"),
    ("{a} and {b} at the same time", "3sg", "3sg"),
    ("{a}, {b}", "3sg", "ing"),
)


def _segment_parts(segment: Segment, rng: np.random.Generator, form: str) -> list[tuple[str, str]]:
    """(template, form) parts for one segment, with an overlaid arm action if any."""
    body = str(rng.choice(action_phrases(segment.action)))
    if segment.arms is None:
        return [(body, form)]
    arms = str(rng.choice(action_phrases(segment.arms)))
    pattern, form_a, form_b = _OVERLAY[int(rng.integers(len(_OVERLAY)))]
    if form == "ing":  # the segment itself is a gerund ("before walking while waving")
        form_a = form_b = "ing"
    return _fill(pattern, {"a": [(body, form_a)], "b": [(arms, form_b)]})


def _fill(pattern: str, slots: dict[str, list[tuple[str, str]]]) -> list[tuple[str, str]]:
    """Split a pattern like "{a}, then {b}" into (template, form) parts; literal text is formless."""
    parts: list[tuple[str, str]] = []
    for piece in re.split(r"(\{[a-d]\})", pattern):
        if not piece.strip():
            continue
        key = piece.strip("{}")
        if piece.startswith("{") and key in slots:
            parts += slots[key]
        else:
            parts.append((piece.strip(), "base"))
    return parts


def _whole_clip_line(program: Program, rng: np.random.Generator) -> CaptionLine:
    subject = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
    segments = program.segments
    progressive = len(segments) == 1 and rng.random() < 0.25
    if len(segments) == 1:
        if progressive:
            parts = [(subject.words + " is", "base")] + _segment_parts(segments[0], rng, "ing")
        else:
            parts = [(subject.words, "base")] + _segment_parts(segments[0], rng, "3sg")
    else:
        joins = {2: _JOIN_2, 3: _JOIN_3, 4: _JOIN_4}[len(segments)]
        for _ in range(6):  # avoid "... and then ... and then ..." when a phrase has its own "then"
            pattern, *forms = joins[int(rng.integers(len(joins)))]
            slots = {
                key: _segment_parts(segment, rng, form)
                for key, segment, form in zip("abcd", segments, forms, strict=False)
            }
            inner = " ".join(template for part in slots.values() for template, _ in part)
            if not (" then " in f" {inner} " and "then" in pattern):
                break
        parts = [(subject.words, "base")] + _fill(pattern, slots)
    return build_line(parts, subject.possessive, capitalise=rng.random() < 0.2, period=rng.random() < 0.5)


def describe(program: Program, rng: np.random.Generator, *, lines: int = 3) -> list[CaptionLine]:
    """Whole-clip captions (`lines` distinct ones when possible) and a timed line per long segment.

    Timed lines cover feature frames [start, end) of a segment at least MIN_FRAMES long, in seconds.
    """
    captions: list[CaptionLine] = []
    seen: set[str] = set()
    for _ in range(lines * 8):
        line = _whole_clip_line(program, rng)
        if line.text not in seen:
            seen.add(line.text)
            captions.append(line)
        if len(captions) == lines:
            break
    if len(program.segments) > 1:
        feature_frames = program.frames - 1
        start = 0
        for segment in program.segments:
            end = min(start + segment.frames, feature_frames)
            if end - start >= sk.MIN_FRAMES:
                subject = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
                parts = [(subject.words, "base")] + _segment_parts(segment, rng, "3sg")
                captions.append(build_line(parts, subject.possessive, start / sk.FPS, end / sk.FPS))
            start = end
    return captions
