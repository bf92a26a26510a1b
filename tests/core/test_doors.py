"""The three registries refuse what would break the rest: a planner without a name or label, a name taken by
another class, an option for arm touches the planner does not take, a touch sensor without a probe name, a scene
source missing part of the Scene protocol; and they list and build what registered."""
import numpy as np
import pytest

from probemde_core.errors import ProbeMDEError, SceneError
from probemde_core.planning import Planner, base, make_planner, planner_label, planner_names, register_planner
from probemde_core.sensing import TouchSensor, make_touch_sensor, register_touch_sensor, touch_sensor_names
from probemde_core.sim.scene import make_scene, scene_from_dict, scene_kinds, scene_source


def test_a_planner_registers_only_with_a_lower_case_name_a_label_and_its_own_options():
    class Nameless(Planner):
        label = "No name"
    with pytest.raises(TypeError, match="lower-case 'name'"):
        register_planner(Nameless)

    class Unlabelled(Planner):
        name = "unlabelled"
    with pytest.raises(TypeError, match="needs a 'label'"):
        register_planner(Unlabelled)

    class Taken(Planner):
        name, label = "random", "Another random"
    with pytest.raises(TypeError, match="'random' is taken"):
        register_planner(Taken)

    class WrongOption(Planner):
        name, label = "wrong_option", "Wrong option"
        arm_touch_options = {"speed": 2}
    with pytest.raises(TypeError, match="name no option of it: speed"):
        register_planner(WrongOption)
    assert "wrong_option" not in planner_names() and "unlabelled" not in planner_names()


def test_a_planner_that_breaks_the_rules_is_refused_at_select(monkeypatch):
    monkeypatch.setattr(base, "_PLANNERS", dict(base._PLANNERS))     # the registry as it was, after the test

    @register_planner
    class Repeats(Planner):
        name, label = "test_repeats", "Repeats"

        def _select(self, prediction, free, n, generator, measured):
            return np.zeros((n, 2), dtype=np.int64)          # the same pixel n times

    class Pred:
        depth = np.ones((4, 4))
    assert planner_label("test_repeats") == "Repeats" and planner_label("no_sparse") == "no_sparse"
    with pytest.raises(ProbeMDEError, match="broke the rules"):
        make_planner("test_repeats").select(Pred(), None, 3, np.random.default_rng(0))
    assert make_planner("test_repeats").select(Pred(), None, 1, np.random.default_rng(0)).tolist() == [[0, 0]]
    assert planner_names()[-1] == "test_repeats"               # after the built-ins


def test_the_registry_holds_the_built_ins_in_report_order():
    assert planner_names() == ("random", "spaced_random", "farthest_point", "greedy_variance", "stein_variance",
                               "greedy_gradient", "probemde", "lookahead")


def test_touch_sensors_are_listed_and_built_by_name():
    assert touch_sensor_names()[:2] == ("gt", "arm")

    class NoName(TouchSensor):
        pass
    with pytest.raises(TypeError, match="'probe' name"):
        register_touch_sensor(NoName)
    with pytest.raises(ProbeMDEError, match="unknown touch sensor 'sonar'"):
        make_touch_sensor("sonar")
    with pytest.raises(ProbeMDEError, match="touch sensor 'gt'"):
        make_touch_sensor("gt", cfg=None)                    # an option the sensor does not take: one line


def test_a_scene_source_must_define_the_whole_protocol_and_descriptions_find_their_source():
    class Half:
        kind = "half"

        def render(self, width, height): ...
    with pytest.raises(TypeError, match="lacks from_seed, from_dict, to_dict, camera, signed_distance"):
        scene_source(Half)
    assert "half" not in scene_kinds() and scene_kinds()[0] == "airway"
    airway = make_scene(100003)
    desc = airway.to_dict()
    assert desc["kind"] == "airway"
    assert scene_from_dict({k: v for k, v in desc.items() if k != "kind"}).to_dict() == desc   # old: no kind
    with pytest.raises(SceneError, match="unknown scene kind 'voxels'"):
        scene_from_dict({**desc, "kind": "voxels"})
    with pytest.raises(SceneError, match="takes no option"):                      # a scene spec's options
        make_scene(100003, kind="airway:somewhere.stl")
    with pytest.raises(SceneError, match="options are key=value"):
        make_scene(100003, kind="mesh:somewhere.stl?units")
