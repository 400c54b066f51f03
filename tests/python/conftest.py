"""Shared fixtures for the FMU tests (fmpy from PyPI is the independent FMI 2.0 importer).

The FMU is fmu/Homeostat.fmu, built by scripts/test-python.sh (or set HOMEOSTAT_FMU).
Every test uses the analytic neo-Hookean material point (parameter model = "neo-hookean") until the
RVE is registered as the default model; tests marked `rve_switch` should then also run with the RVE.
"""
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def pytest_configure(config):
    config.addinivalue_line("markers", "rve_switch: switch to the RVE default model once it is registered")


@pytest.fixture(scope="session")
def fmu_path():
    path = pathlib.Path(os.environ.get("HOMEOSTAT_FMU", ROOT / "fmu" / "Homeostat.fmu"))
    if not path.is_file():
        pytest.fail(f"{path} not found: run scripts/test-python.sh (cargo build --release; homeostat pack)")
    return str(path)


@pytest.fixture(scope="session")
def model_description(fmu_path):
    from fmpy import read_model_description

    return read_model_description(fmu_path)


@pytest.fixture(scope="session")
def unzipdir(fmu_path, tmp_path_factory):
    from fmpy import extract

    return extract(fmu_path, unzipdir=str(tmp_path_factory.mktemp("fmu")))


@pytest.fixture(scope="session")
def vr(model_description):
    return {v.name: v.valueReference for v in model_description.modelVariables}
