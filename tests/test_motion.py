import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annotate.labels.motion import CLOSE, PHRASES, MotionThresholds, direction_words, displacement_to_segment_end


@pytest.mark.parametrize(
    "d_cm, words",
    [
        ((0.0, 0.0, 0.0), "close"),
        ((0.5, 0.5, 0.5), "close"),  # |d| = 0.87 cm < 1 cm
        ((5.0, 0.0, 0.0), "forward"),
        ((-5.0, 0.0, 0.0), "backward"),
        ((0.0, 3.0, 0.0), "left"),
        ((0.0, -3.0, 0.0), "right"),
        ((0.0, 0.0, 2.0), "up"),
        ((0.0, 0.0, -2.0), "down"),
        ((10.0, -4.0, -3.0), "forward right down"),
        ((-2.0, 2.0, 2.0), "backward left up"),
        ((20.0, 0.5, -0.5), "forward"),  # small components stay silent
        ((0.8, 0.8, 0.0), "forward"),  # 1.13 cm, no axis over 1 cm: the dominant axis speaks
        ((0.7, -0.9, 0.0), "right"),
    ],
)
def test_words_at_known_displacements(d_cm, words):
    assert direction_words(np.array([d_cm]) / 100.0)[0] == words


def test_thresholds_are_options():
    d = np.array([[0.03, 0.0, 0.0]])
    assert direction_words(d, MotionThresholds(close_cm=5.0))[0] == CLOSE
    assert direction_words(np.array([[0.05, 0.02, 0.0]]), MotionThresholds(axis_cm=3.0))[0] == "forward"
    with pytest.raises(ValueError):
        MotionThresholds(close_cm=0)


def _reference(d, close=0.01, axis=0.01):
    """Per-step reference implementation the vectorised code must match."""
    if np.linalg.norm(d) < close:
        return "close"
    words = []
    names = (("backward", "forward"), ("right", "left"), ("down", "up"))
    for i in range(3):
        if abs(d[i]) >= axis:
            words.append(names[i][int(d[i] > 0)])
    if not words:
        i = int(np.argmax(np.abs(d)))
        words.append(names[i][int(d[i] > 0)])
    return " ".join(words)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(*[st.floats(-0.3, 0.3, allow_nan=False)] * 3), min_size=1, max_size=50))
def test_vectorised_matches_reference(rows):
    d = np.array(rows, dtype=np.float64)
    got = direction_words(d)
    assert list(got) == [_reference(r) for r in d]
    assert set(got) <= set(PHRASES)


def test_displacement_to_segment_end():
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [3, 5, 0]], dtype=float)
    d = displacement_to_segment_end(pos, np.array([0, 2]), np.array([2, 4]))
    # steps 0, 1 end at pos[2]; steps 2, 3 end at pos[4] (the observation after the last action)
    np.testing.assert_array_equal(d, [[2, 0, 0], [1, 0, 0], [1, 5, 0], [0, 5, 0]])
    with pytest.raises(ValueError):
        displacement_to_segment_end(pos, np.array([0, 3]), np.array([2, 4]))  # gap
