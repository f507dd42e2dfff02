"""n-step windows: returns by hand, no bootstrap across a collision, truncation, batch carry-over."""

import torch
from tensordict import TensorDict

from torchrl_gdq.train.nstep import NStepBuilder

KEY = ("agents", "observation")


def _batch(rewards, terminated, done, offset=0.0):
    """rewards/terminated: [T, N]; done: [T] -> a [1, T] collector batch with obs = t + offset."""
    r = torch.as_tensor(rewards, dtype=torch.float32)
    T, N = r.shape
    obs = (torch.arange(T, dtype=torch.float32) + offset).view(1, T, 1, 1).expand(1, T, N, 1)
    return TensorDict(
        {
            KEY: obs.clone(),
            ("agents", "action"): torch.zeros(1, T, N, 1, dtype=torch.long),
            ("next", *KEY): obs + 0.5,
            ("next", "agents", "reward"): r.view(1, T, N, 1),
            ("next", "agents", "terminated"): torch.as_tensor(terminated).view(1, T, N, 1),
            ("next", "done"): torch.as_tensor(done).view(1, T, 1),
        },
        batch_size=[1, T],
    )


def test_returns_stop_at_the_robot_terminal_step():
    g = 0.9
    rewards = [[1.0, 1.0], [-1.0, 2.0], [5.0, 3.0], [7.0, 4.0], [0.0, 0.0], [0.0, 0.0]]
    term = [[False, False], [True, False], [False, False], [False, False], [False, False],
            [False, False]]  # fmt: skip
    out = NStepBuilder(3, g, [KEY])(_batch(rewards, term, [False] * 6))
    G = out["next", "agents", "reward"].squeeze(-1)
    T = out["next", "agents", "terminated"].squeeze(-1)
    # start 0, robot 0 crashes at step 1: G = 1 + g * (-1), terminal, the 5 after the respawn is not added
    assert torch.allclose(G[0], torch.tensor([1 - g, 1 + 2 * g + 3 * g * g]))
    assert T[0].tolist() == [True, False]
    # start 1: the crash itself, terminal, nothing after it
    assert torch.allclose(G[1, 0], torch.tensor(-1.0)) and T[1].tolist() == [True, False]
    # start 2: robot 0's new life, 3 steps, not terminal
    assert torch.allclose(G[2, 0], torch.tensor(5 + 7 * g + 0.0)) and not T[2, 0]
    assert out["steps_to_next_obs"].squeeze(-1).tolist() == [3, 3, 3, 3]
    # s' is the observation after the window's last step
    assert out["next", *KEY][:, 0, 0].tolist() == [2.5, 3.5, 4.5, 5.5]


def test_env_truncation_shortens_the_window_for_everyone():
    rewards = [[1.0], [1.0], [1.0], [1.0]]
    term = [[False]] * 4
    done = [False, True, False, False]  # horizon reached after step 1
    out = NStepBuilder(3, 0.5, [KEY])(_batch(rewards, term, done))
    assert out["steps_to_next_obs"].squeeze(-1).tolist() == [2, 1]
    assert out["next", "agents", "reward"].squeeze(-1).squeeze(-1).tolist() == [1.5, 1.0]
    assert not out["next", "agents", "terminated"].any()
    assert out["next", *KEY][:, 0, 0].tolist() == [1.5, 1.5]


def test_windows_complete_across_batches():
    nb = NStepBuilder(3, 1.0, [KEY])
    first = nb(_batch([[1.0]] * 4, [[False]] * 4, [False] * 4))
    assert first.numel() == 2  # the last 2 steps wait for the next batch
    second = nb(_batch([[10.0]] * 4, [[False]] * 4, [False] * 4, offset=4.0))
    assert second.numel() == 4
    assert second["next", "agents", "reward"].flatten().tolist() == [12.0, 21.0, 30.0, 30.0]
    assert second[KEY][:, 0, 0].tolist() == [2.0, 3.0, 4.0, 5.0]
    state = nb.state_dict()
    restored = NStepBuilder(3, 1.0, [KEY])
    restored.load_state_dict(state)
    b = _batch([[1.0]] * 4, [[False]] * 4, [False] * 4)
    assert (restored(b.clone()) == nb(b.clone())).all()


def test_one_step_is_identity():
    b = _batch([[1.0, 2.0], [3.0, 4.0]], [[False, True], [False, False]], [False, False])
    out = NStepBuilder(1, 0.99, [KEY])(b)
    assert torch.equal(
        out["next", "agents", "reward"], b["next", "agents", "reward"].reshape(2, 2, 1)
    )
    assert torch.equal(out["next", "agents", "terminated"],
                       b["next", "agents", "terminated"].reshape(2, 2, 1))  # fmt: skip
    assert out["steps_to_next_obs"].flatten().tolist() == [1, 1]


def test_windows_longer_than_a_batch_wait_for_later_batches():
    """n = 5 over batches of 2 steps: nothing is lost while the first window fills."""
    nb = NStepBuilder(5, 1.0, [KEY])
    outs = [nb(_batch([[float(10 * b + t)] for t in range(2)], [[False]] * 2, [False] * 2,
                      offset=2.0 * b)) for b in range(4)]  # fmt: skip
    assert [o.shape[0] for o in outs] == [0, 0, 2, 2]  # 8 steps in, 4 windows of 5 complete
    # windows from steps 0 and 1: 0+1+10+11+20 and 1+10+11+20+21
    assert outs[2]["next", "agents", "reward"].flatten().tolist() == [42.0, 63.0]
    assert outs[2][KEY][:, 0, 0].tolist() == [0.0, 1.0]
    assert outs[3][KEY][:, 0, 0].tolist() == [2.0, 3.0]
