"""MT3's language retrieval: a template parser and the candidate demos it selects.

MT3 retrieves by language first: the task name's skill (and the target object's class) keep
the demos that can be reused; geometry then ranks them. Task names follow fixed templates
(MT3 parses templated instructions; no language model is needed or downloadable here):

    pick up the <object>                       -> skill "pick"
    push the <object> to the <left|right|front|back>  -> skill "push", direction
    insert the <object> into the <other>       -> skill "insert"
    place the <object> in|on|into the <other>  -> skill "place"
    open the <object>                          -> skill "open"

An object phrase is optional descriptors then a class noun: ``"small red mug"`` is class
``"mug"`` with descriptors ``("small", "red")``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

__all__ = ["TEMPLATES", "TaskName", "candidates", "parse_task"]

_OBJ = r"(?:the |a |an )?(?P<{0}>[a-z][a-z0-9_\- ]*?)"
#: skill -> regular expression over the lower-cased, whitespace-normalised name.
TEMPLATES: dict[str, str] = {
    "pick": rf"pick up {_OBJ.format('object')}",
    "push": rf"push {_OBJ.format('object')} to the (?P<direction>left|right|front|back)",
    "insert": rf"insert {_OBJ.format('object')} into {_OBJ.format('other')}",
    "place": rf"place {_OBJ.format('object')} (?:in|on|into|onto) {_OBJ.format('other')}",
    "open": rf"open {_OBJ.format('object')}",
}
_FORMS = ["pick up the <object>", "push the <object> to the <left|right|front|back>",
          "insert the <object> into the <other>", "place the <object> in|on the <other>", "open the <object>"]


@dataclass(frozen=True)
class TaskName:
    """A parsed task name: ``skill``, the target object's ``object_class`` (its last word) and
    ``descriptors``, the ``other`` object's class (insert/place), and the push ``direction``."""

    text: str
    skill: str
    object_class: str
    descriptors: tuple[str, ...] = ()
    other_class: str | None = None
    direction: str | None = None


def _phrase(phrase: str) -> tuple[str, tuple[str, ...]]:
    words = phrase.split()
    return words[-1], tuple(words[:-1])


def parse_task(text: str) -> TaskName:
    """Parse a templated task name (see the module docstring); a ValueError names the templates otherwise."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"parse_task: expected a task name such as 'pick up the mug', got {text!r}")
    norm = " ".join(text.lower().strip().rstrip(".").split())
    for skill, pattern in TEMPLATES.items():
        m = re.fullmatch(pattern, norm)
        if m is None:
            continue
        obj, desc = _phrase(m.group("object"))
        other = _phrase(m.group("other"))[0] if "other" in m.groupdict() else None
        return TaskName(text, skill, obj, desc, other, m.groupdict().get("direction"))
    raise ValueError(f"parse_task: {text!r} matches no task template; the templates are: " + "; ".join(_FORMS))


def candidates(task: str | TaskName, library: Sequence[str | TaskName], *, match_class: bool = True) -> list[int]:
    """Indices of the library demos that share the task's skill (and target object class, and for
    insert/place the other object's class): MT3's language filter before geometric retrieval.

    Raises:
        LookupError: no demo has the skill (``"no demo for skill X"``) or none of them the class;
            never a random pick.
    """
    task = task if isinstance(task, TaskName) else parse_task(task)
    parsed = [d if isinstance(d, TaskName) else parse_task(d) for d in library]
    same_skill = [i for i, d in enumerate(parsed) if d.skill == task.skill]
    if not same_skill:
        skills = sorted({d.skill for d in parsed})
        raise LookupError(f"no demo for skill {task.skill!r} ({task.text!r}); the library has demos for {skills}")
    if not match_class:
        return same_skill
    same = [i for i in same_skill if parsed[i].object_class == task.object_class
            and (task.other_class is None or parsed[i].other_class == task.other_class)
            and (task.direction is None or parsed[i].direction == task.direction)]
    if not same:
        classes = sorted({parsed[i].object_class for i in same_skill})
        raise LookupError(f"no demo for skill {task.skill!r} on a {task.object_class!r} ({task.text!r}); demos of that "
                          f"skill are on {classes}")
    return same
