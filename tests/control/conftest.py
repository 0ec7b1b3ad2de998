import pytest

from control_rig import make


@pytest.fixture
def faulty_rig():
    """The benchmark's fault levels: 5 % missed steps, 3 um backlash, 2 % dropped frames."""
    return make(7, missed_step_probability=0.05, backlash_um=3.0, drop_probability=0.02)


@pytest.fixture
def clean_rig():
    return make(11, calibrate=False)
