import pytest

from pipeline.body.model import BodyModel


@pytest.fixture(scope="session")
def body_model() -> BodyModel:
    return BodyModel()
