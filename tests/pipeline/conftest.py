import pytest

from pipeline.body_model import BodyModel


@pytest.fixture(scope="session")
def body_model() -> BodyModel:
    return BodyModel()
