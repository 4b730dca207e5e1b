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
