"""Shared fixtures: the paper vehicle's robust design is computed once per test session."""

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")


@pytest.fixture(scope="session", autouse=True)
def _test_catalogue(tmp_path_factory):
    """Runs made by the tests go to a catalogue of this test session, not ./runs/."""
    path = tmp_path_factory.mktemp("catalogue") / "catalogue.sqlite"
    old = os.environ.get("SAUCER_CATALOGUE")
    os.environ["SAUCER_CATALOGUE"] = str(path)
    yield path
    if old is None:
        os.environ.pop("SAUCER_CATALOGUE", None)
    else:
        os.environ["SAUCER_CATALOGUE"] = old


@pytest.fixture(scope="session")
def paper_params():
    from plant.params import load_params

    return load_params()


@pytest.fixture(scope="session")
def paper_design(paper_params):
    from controller.design import design_attitude

    return design_attitude(paper_params)


@pytest.fixture(scope="session")
def paper_gains(paper_design, paper_params, tmp_path_factory):
    """(gains document, path of the gains file) of the paper design."""
    from controller.design import gains_document, write_json_atomic

    doc = gains_document(paper_design, paper_params)
    path = tmp_path_factory.mktemp("gains") / "saucer_gains.json"
    write_json_atomic(path, doc)
    return doc, path
