import bz2
import os
import pickle

import numpy as np
import pytest

from annotate.safe_pickle import ForbiddenPickleError, load_restricted, loads_restricted


def test_admits_what_traces_hold(tmp_path):
    trace = [[{"solver_class": "Solver", "solver_random_id": 5, "target_pose": ([np.float32(0.1)], [1.0, 0.0]),
               "area_direction": np.array([0.0, 1.0, 0.0]), "actor": ("red cube", 51), "ids": {1, 2},
               "n": np.int64(3)}]]
    for protocol in (2, 4, 5):
        path = tmp_path / f"t{protocol}.pickle.bz2"
        with bz2.BZ2File(path, "w") as fh:
            pickle.dump(trace, fh, protocol=protocol)
        back = load_restricted(path)
        assert back[0][0]["actor"] == ("red cube", 51)
        np.testing.assert_array_equal(back[0][0]["area_direction"], [0.0, 1.0, 0.0])
        assert back[0][0]["n"] == 3


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /tmp/hyt-pwned",))


def test_refuses_code_and_names_file_and_global(tmp_path):
    path = tmp_path / "action_trace.pickle.bz2"
    with bz2.BZ2File(path, "w") as fh:
        pickle.dump([[{"solver_class": _Evil()}]], fh)
    with pytest.raises(ForbiddenPickleError) as err:
        load_restricted(path)
    assert str(path) in str(err.value)
    assert "posix.system" in str(err.value) or "os.system" in str(err.value)
    assert not os.path.exists("/tmp/hyt-pwned")


def test_refuses_builtins_that_run_code():
    payload = pickle.dumps(None)
    assert loads_restricted(payload) is None
    evil = b"cbuiltins\neval\n(S'1+1'\ntR."
    with pytest.raises(ForbiddenPickleError, match="builtins.eval"):
        loads_restricted(evil, "x.pkl")
