"""MT3's template parser and language filter."""

import pytest

from robozoo.collectors.retrieval import candidates, parse_task


def test_templates_parse_skill_class_descriptors_other_and_direction():
    t = parse_task("Pick up the small red Mug.")
    assert (t.skill, t.object_class, t.descriptors, t.other_class) == ("pick", "mug", ("small", "red"), None)
    t = parse_task("insert the square peg into the hole")
    assert (t.skill, t.object_class, t.descriptors, t.other_class) == ("insert", "peg", ("square",), "hole")
    t = parse_task("push  the box to the left")
    assert (t.skill, t.object_class, t.direction) == ("push", "box", "left")
    assert parse_task("place the cube on the plate").other_class == "plate"
    assert parse_task("open the drawer").skill == "open"


@pytest.mark.parametrize("bad", ["", "   ", "lift the mug", "push the box to the ceiling", "pick up", 3])
def test_malformed_names_are_refused_with_the_templates(bad):
    with pytest.raises(ValueError, match="template|expected a task name"):
        parse_task(bad)


def test_candidates_keep_skill_and_class_and_refuse_a_random_pick():
    lib = ["pick up the red mug", "pick up the box", "push the mug to the left", "pick up the blue mug",
           "insert the peg into the hole"]
    assert candidates("pick up the green mug", lib) == [0, 3]  # descriptors do not filter: geometry ranks those
    assert candidates("push the mug to the left", lib) == [2]
    assert candidates("pick up the bowl", lib, match_class=False) == [0, 1, 3]
    with pytest.raises(LookupError, match="no demo for skill 'open'"):
        candidates("open the drawer", lib)
    with pytest.raises(LookupError, match="on a 'bowl'"):
        candidates("pick up the bowl", lib)
