"""Upload inspection in sandbox processes: verdicts, a hanging parse, a busy pool."""

from __future__ import annotations

import pytest

from service.inspect import Inspector, UploadRejected
from tests.service.badinputs import nan_obj

TRIANGLE = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"


@pytest.fixture(scope="module")
def inspector():
    insp = Inspector(size=1, timeout_s=2.0)
    yield insp
    insp.close()


def test_good_bad_and_unknown_uploads(inspector):
    assert inspector.inspect(TRIANGLE, "t.obj", 100) == ("obj", True)
    with pytest.raises(UploadRejected) as bad:
        inspector.inspect(nan_obj(), "nan.obj", 100)
    assert bad.value.status == 422 and "NaN" in bad.value.reason
    with pytest.raises(UploadRejected) as unknown:
        inspector.inspect(b"\x00\x01\x02" * 100, "x.bin", 100)
    assert unknown.value.status == 415


def test_a_parse_over_the_time_limit_is_cut_off_and_the_reader_replaced():
    insp = Inspector(size=1, timeout_s=0.001)  # no reader answers within a millisecond
    try:
        cloud = b"".join(b"v %d 0 0\n" % i for i in range(20_000))
        with pytest.raises(UploadRejected) as slow:
            insp.inspect(cloud, "cloud.obj", 5_000_000)
        assert slow.value.status == 422 and "longer than" in slow.value.reason
        insp.timeout_s = 30.0
        assert insp.inspect(TRIANGLE, "t.obj", 100) == ("obj", True)  # a fresh process
        assert len(insp._all) == 1
    finally:
        insp.close()


def test_a_busy_pool_answers_429(inspector):
    held = inspector._idle.get()  # every reader busy with another upload
    try:
        with pytest.raises(UploadRejected) as busy:
            inspector.inspect(TRIANGLE, "t.obj", 100)
        assert busy.value.status == 429
    finally:
        inspector._idle.put(held)
