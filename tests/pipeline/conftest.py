from tests.beam_jobs.conftest import single_dataset  # noqa: F401 - shared fixture
