import numpy as np

from daemon.core.decision import DecisionStage


def test_threshold_queue_majority():
    st = DecisionStage(threshold=0.7, queue=5, majority=0.5)
    out = st.step(np.array([0.65, 0.35]))
    assert out.label == "none" and out.reason == "below_threshold" and out.votes_left == 0
    for _ in range(2):
        out = st.step(np.array([0.2, 0.8]))
    assert out.label == "none" and out.reason == "no_majority" and out.votes_right == 2
    out = st.step(np.array([0.1, 0.9]))
    assert out.label == "right" and out.reason == "ok" and out.votes_right == 3
    for _ in range(3):
        out = st.step(np.array([0.9, 0.1]))
    assert (out.votes_left, out.votes_right) == (3, 2) and out.label == "left"
    assert out.p_left == 0.9 and out.p_right == 0.1


def test_abstentions_do_not_vote_and_reset_empties_queue():
    st = DecisionStage(threshold=0.5, queue=3)
    for _ in range(3):
        st.step(np.array([0.1, 0.9]))
    out = st.step(None, "artifact")
    assert out.label == "none" and out.reason == "artifact" and out.p_left is None
    assert st.votes == (0, 3)
    st.reset()
    out = st.step(np.array([0.4, 0.6]))
    assert out.label == "none" and st.votes == (0, 1)


def test_batch_labels_equal_the_step_loop_and_leave_its_queue():
    """DecisionStage.labels gives step's labels and queue, over abstentions, thresholds the
    probabilities straddle, several queues and majorities, in one call or in pieces."""
    rng = np.random.default_rng(3)
    p_right = np.clip(0.5 + 0.25 * np.sin(np.arange(3000) / 40.0) + 0.2 * rng.standard_normal(3000), 0, 1)
    p = np.column_stack([1.0 - p_right, p_right])
    p[rng.random(3000) < 0.05] = np.nan
    p[100] = [0.5, 0.5]  # a tie goes to left, as step's argmax
    code = {"left": 0, "right": 1, "none": -1}
    for threshold, queue, majority in ((0.5, 1, 0.5), (0.55, 4, 0.5), (0.6, 16, 0.5), (0.7, 5, 0.75), (0.9, 8, 0.5)):
        live = DecisionStage(threshold, queue, majority)
        want = np.array([code[live.step(None if np.isnan(r[0]) else r).label] for r in p])
        batch = DecisionStage(threshold, queue, majority)
        np.testing.assert_array_equal(batch.labels(p), want)
        assert batch.votes == live.votes and list(batch._votes) == list(live._votes)
        pieces = DecisionStage(threshold, queue, majority)
        got = np.concatenate([pieces.labels(p[a:b]) for a, b in ((0, 7), (7, 1000), (1000, 1001), (1001, 3000))])
        np.testing.assert_array_equal(got, want)
        assert list(pieces._votes) == list(live._votes)
        assert 0.05 < np.mean(want == -1) < 0.95  # the thresholds matter here
