"""``CloudSettings``: the cloud's settings in one dataclass (``PlanOptions(cloud=...)``), with the defaults the flat
``PlanOptions.cloud_*`` fields had before, and bad values refused with the field named."""

import dataclasses

import pytest

import planner
from planner.world.surface import SurfaceSettings

# the defaults of the flat fields this replaces (PlanOptions.cloud_radius ... surface, before issue 34 item 3)
OLD_DEFAULTS = {
    "radius": None,  # cloud_radius
    "cell": 0.015,  # cloud_cell
    "clearance": 0.015,  # cloud_clearance
    "ramp": 0.025,  # cloud_ramp
    "floor": 0.005,  # cloud_floor
    "max_iter": None,  # cloud_max_iter
    "seed_resolution": 0.05,  # cloud_seed_resolution
    "seed_simplifier": "full",  # cloud_seed_simplifier
    "scene_density": 1500.0,  # cloud_density
    "self_filter": True,
    "self_filter_padding": 0.02,
    "surface": SurfaceSettings(edge=None, neighbours=None, max_tilt=45.0),
}

# the rest of PlanOptions and the settings whose comments moved to docs/tuning.md: unchanged defaults
OLD_PLAN_DEFAULTS = {
    "seed_validity": "exact",
    "seed_clearance": 0.0,
    "seed_attempts": 3,
    "retreat_first": True,
    "seed_quick": 0.5,
    "restart_range": 1.0,
    "refine_attempts": 4,
    "fallback_to_seed": True,
    "time_limit": 10.0,
    "project_seed": True,
    "tool_line_seed": True,
}
OLD_SEED_DEFAULTS = {"resolution": 0.1, "simplifier": "shortcut", "range": None, "time_limit": 5.0}
OLD_TRAJOPT_DEFAULTS = {"max_iter": 8, "barrier": "monotone", "mu_init": 1e-3, "floor": 0.005, "extra_locations": ()}


def test_defaults_equal_the_old_flat_defaults():
    cloud = planner.PlanOptions().cloud
    assert isinstance(cloud, planner.CloudSettings)
    assert {f.name: getattr(cloud, f.name) for f in dataclasses.fields(cloud)} == OLD_DEFAULTS
    options = planner.PlanOptions()
    assert {name: getattr(options, name) for name in OLD_PLAN_DEFAULTS} == OLD_PLAN_DEFAULTS
    assert {name: getattr(options.seed, name) for name in OLD_SEED_DEFAULTS} == OLD_SEED_DEFAULTS
    assert {name: getattr(options.trajopt, name) for name in OLD_TRAJOPT_DEFAULTS} == OLD_TRAJOPT_DEFAULTS


def test_the_old_flat_names_are_gone():
    names = {f.name for f in dataclasses.fields(planner.PlanOptions)}
    assert not names & {"cloud_radius", "cloud_cell", "cloud_density", "self_filter", "surface"}
    with pytest.raises(TypeError):
        planner.PlanOptions(cloud_radius=0.01)


def test_given_settings_reach_the_options():
    options = planner.PlanOptions(cloud=planner.CloudSettings(radius=0.01, self_filter=False, surface=None))
    assert options.cloud.radius == 0.01 and not options.cloud.self_filter and options.cloud.surface is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.cloud.radius = 0.02


def test_negative_radius_names_the_field():
    with pytest.raises(planner.InputError, match=r"CloudSettings\.radius .*got -1"):
        planner.PlanOptions(cloud=planner.CloudSettings(radius=-1))


@pytest.mark.parametrize(
    "field, bad",
    [
        ("radius", float("nan")),
        ("radius", "1 cm"),
        ("cell", 0.0),
        ("cell", float("inf")),
        ("clearance", -0.001),
        ("ramp", float("nan")),
        ("floor", -1.0),
        ("self_filter_padding", -0.02),
        ("self_filter_padding", "2 cm"),
        ("max_iter", 0),
        ("max_iter", 2.5),
        ("seed_resolution", 0.0),
        ("seed_simplifier", "smooth"),
        ("scene_density", 0.0),
        ("surface", "triangles"),
    ],
)
def test_bad_values_raise_naming_the_field(field, bad):
    with pytest.raises(planner.InputError, match=rf"CloudSettings\.{field}"):
        planner.CloudSettings(**{field: bad})


def test_options_refuse_a_cloud_that_is_not_cloud_settings():
    with pytest.raises(planner.InputError, match=r"PlanOptions\.cloud .*dict"):
        planner.PlanOptions(cloud={"radius": 0.01})
