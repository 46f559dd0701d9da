import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="session")
def model():
    from afmgen.spec.schema import load_model

    return load_model()


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    """Build into a per-session cache so tests never depend on a developer's cache."""
    if "AFMGEN_TEST_SHARED_CACHE" not in os.environ:
        os.environ["AFMGEN_CACHE_DIR"] = str(tmp_path_factory.mktemp("afmgen-cache"))
    yield
