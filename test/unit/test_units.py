"""The shared units and defaults (``origami_ros.units``) agree with the configuration."""
from origami_ros.model.params import ModelParams
from origami_ros.units import D_MAX_MM, MM


def test_d_max_default_is_the_models():
    assert D_MAX_MM == ModelParams.from_config().d_max


def test_mm_converts_to_metres():
    assert 25.0 * MM == 0.025
