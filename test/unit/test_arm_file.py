"""The arm file (docs/spec/calibration.md): read/write exactly, nominal defaults, clear errors."""
import numpy as np
import pytest
import yaml

from origami_ros.calibration.arm_file import ArmFile, load_arm, nominal_arm_path
from origami_ros.model.params import ModelParams
from origami_ros.sim.thermal import ThermalParams, stiffness_from_temperature


def test_nominal_file_is_the_nominal_model():
    arm = load_arm()
    assert nominal_arm_path().is_file()
    assert arm.is_nominal and arm.n_modules == 5
    assert arm.model_params() == ModelParams.from_config()
    assert arm.thermal_params() == ThermalParams.from_config()
    assert arm.sensors.exact


def test_empty_file_means_nominal(tmp_path):
    p = tmp_path / 'empty.yaml'
    p.write_text('')
    arm = ArmFile.load(p)
    assert arm.is_nominal and arm.stiffness_scale == (1.0,) * 15


def test_round_trip_is_exact(tmp_path):
    arm = ArmFile(name='lab-arm-1', n_modules=3, model={'kappa': 0.61, 'force_limit': 0.13},
                  thermal={'t_glass': 58.5, 'tau': 6.25},
                  stiffness_scale=tuple(np.linspace(0.8, 1.2, 9)),
                  tendon_offset_mm=(0.5, -1.25, 2.0))
    p = arm.save(tmp_path / 'a' / 'arm.yaml')
    back = ArmFile.load(p)
    assert back.to_dict() == arm.to_dict()
    raw = yaml.safe_load(p.read_text())
    assert list(raw) == ['name', 'n_modules', 'model', 'thermal', 'stiffness_scale',
                         'tendon_offset_mm', 'sensors']
    assert raw['model']['kappa'] == 0.61 and raw['thermal']['t_glass'] == 58.5
    assert not list((tmp_path / 'a').glob('*.tmp'))


def test_stiffness_is_curve_times_scale():
    scale = np.linspace(0.7, 1.3, 15)
    arm = ArmFile(stiffness_scale=tuple(scale), thermal={'t_glass': 62.0})
    T = np.linspace(25.0, 80.0, 15)
    expect = stiffness_from_temperature(T, ThermalParams.from_config(t_glass=62.0)) * scale
    np.testing.assert_allclose(arm.stiffness(T), expect)
    p = arm.model_params()  # scaled joints leave [0.4, 2.5]: the physics range is widened
    assert p.s_min <= expect.min() and p.s_max >= expect.max()
    fm = arm.forward_model()
    eq = fm.solve(np.array([10.0, 0.0, 0.0]), arm.stiffness(T))
    assert eq.converged


def test_offset_is_clipped_to_the_tendon_range():
    arm = ArmFile(tendon_offset_mm=(2.0, -3.0, 0.0))
    d_max = arm.model_params().d_max
    np.testing.assert_allclose(arm.pulled_mm([1.0, 1.0, d_max]), [3.0, 0.0, d_max])


@pytest.mark.parametrize('data, needle', [
    ({'stiffnes_scale': [1.0] * 15}, 'unknown keys'),
    ({'stiffness_scale': [1.0] * 14}, 'stiffness_scale must have 15'),
    ({'stiffness_scale': [1.0] * 14 + [-1.0]}, 'must be > 0'),
    ({'tendon_offset_mm': [0.0, float('nan'), 0.0]}, 'non-finite'),
    ({'model': {'kapa': 0.5}}, 'kapa'),
    ({'model': {'kappa': -0.5}}, 'kappa must be > 0'),
    ({'thermal': {'t_glass': 90.0}}, 't_rigid < t_glass < t_soft'),
    ({'sensors': {'tip_noise_mm': -1}}, 'tip_noise_mm'),
    ({'sensors': {'tip_nois_mm': 1}}, 'unknown sensors keys'),
    ({'n_modules': 0}, 'n_modules'),
])
def test_bad_files_name_the_key(tmp_path, data, needle):
    p = tmp_path / 'bad.yaml'
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=needle):
        ArmFile.load(p)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(FileNotFoundError, match='does not exist'):
        ArmFile.load(tmp_path / 'nope.yaml')
    p = tmp_path / 'list.yaml'
    p.write_text('- 1\n- 2\n')
    with pytest.raises(ValueError, match='mapping'):
        ArmFile.load(p)
