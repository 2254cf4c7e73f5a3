import numpy as np
import pytest
import torch

from arise.replay import ReplayBuffer, as_tensors, range_normalize


def fill(buffer: ReplayBuffer, count: int) -> None:
    for i in range(count):
        buffer.remember(np.full(3, i, np.float32), np.full(2, i / 100, np.float32), float(i),
                        np.full(3, i + 1, np.float32), terminated=i % 7 == 0, truncated=i % 5 == 0)


def test_ring_wraps_and_overwrites_oldest() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=3, act_dim=2, seed=0)
    fill(buffer, 25)
    assert len(buffer) == 10
    assert buffer.position == 5
    assert sorted(buffer.rewards.tolist()) == [float(i) for i in range(15, 25)]
    assert buffer.rewards[4] == 24.0 and buffer.rewards[5] == 15.0


def test_samples_are_whole_transitions_from_the_filled_part() -> None:
    buffer = ReplayBuffer(capacity=100, obs_dim=3, act_dim=2, seed=0)
    fill(buffer, 30)
    batch = buffer.samples(30)
    assert batch.obs.shape == (30, 3) and batch.actions.shape == (30, 2) and batch.rewards.shape == (30,)
    assert set(batch.rewards.tolist()) <= set(range(30))
    i = batch.rewards.astype(int)
    np.testing.assert_array_equal(batch.obs[:, 0], i)
    np.testing.assert_array_equal(batch.next_obs[:, 0], i + 1)
    np.testing.assert_array_equal(batch.terminated, (i % 7 == 0).astype(np.float32))
    np.testing.assert_array_equal(batch.truncated, (i % 5 == 0).astype(np.float32))


def test_sampling_is_uniform_and_seeded() -> None:
    a, b = ReplayBuffer(1000, 3, 2, seed=7), ReplayBuffer(1000, 3, 2, seed=7)
    fill(a, 10)
    fill(b, 10)
    np.testing.assert_array_equal(a.samples(10).rewards, b.samples(10).rewards)  # same seed, same draws
    draws = np.concatenate([a.samples(10).rewards for _ in range(2000)])
    counts = np.bincount(draws.astype(int), minlength=10)
    assert counts.min() > 1700 and counts.max() < 2300  # 2000 expected per slot


def test_cannot_sample_more_than_stored() -> None:
    buffer = ReplayBuffer(100, 3, 2, seed=0)
    fill(buffer, 3)
    with pytest.raises(ValueError, match="cannot sample 4"):
        buffer.samples(4)


def test_report_range_normalisation_maps_range_onto_unit_interval() -> None:
    np.testing.assert_allclose(range_normalize(np.array([-5.0, 0.0, 5.0]), 10.0), [0.0, 0.5, 1.0])
    x = np.array([0.3])
    assert range_normalize(x, None) is x
    buffer = ReplayBuffer(10, 3, 2, seed=0)
    buffer.remember(np.array([-5.0, 0, 5]), np.array([-1.0, 1.0]), 1.0, np.array([5.0, 5, 5]), False,
                    state_range=10.0, action_range=2.0)
    np.testing.assert_allclose(buffer.obs[0], [0, 0.5, 1])
    np.testing.assert_allclose(buffer.actions[0], [0, 1])
    np.testing.assert_allclose(buffer.next_obs[0], [1, 1, 1])


def test_state_dict_round_trip_continues_identically() -> None:
    a = ReplayBuffer(20, 3, 2, seed=3)
    fill(a, 27)
    b = ReplayBuffer(20, 3, 2, seed=99)
    b.load_state_dict(a.state_dict())
    assert (len(b), b.position) == (len(a), a.position)
    np.testing.assert_array_equal(a.samples(16).obs, b.samples(16).obs)


def episode_buffer(n_step: int, capacity: int = 100) -> ReplayBuffer:
    """Rewards 1, 2, 3, ...; obs i, next_obs i + 1; a fall after reward 4 and a time limit after 7."""
    buffer = ReplayBuffer(capacity, obs_dim=1, act_dim=1, seed=0, n_step=n_step, gamma=0.5)
    for i in range(9):
        buffer.remember(np.full(1, i, np.float32), np.zeros(1, np.float32), float(i + 1), np.full(1, i + 1, np.float32),
                        terminated=i == 3, truncated=i == 6)
    return buffer


def test_n_step_returns_sum_discounted_rewards_up_to_an_episode_end() -> None:
    batch = episode_buffer(n_step=3).gather(np.array([0, 1, 2, 3, 4, 5, 6, 7, 8]))
    # slot 0: 1 + 0.5 * 2 + 0.25 * 3, bootstrapping from s_3 with 0.5^3; slot 2 reaches the fall at slot 3
    np.testing.assert_allclose(batch.rewards, [2.75, 4.5, 5.0, 4.0, 9.75, 9.5, 7.0, 12.5, 9.0])
    np.testing.assert_array_equal(batch.next_obs[:, 0], [3, 4, 4, 4, 7, 7, 7, 9, 9])
    np.testing.assert_array_equal(batch.terminated, [0, 1, 1, 1, 0, 0, 0, 0, 0])  # the fall ends slots 1-3
    np.testing.assert_array_equal(batch.truncated, [0, 0, 0, 0, 1, 1, 1, 0, 0])  # the time limit 4-6: they bootstrap
    # slot 7 stops at the newest transition (8): two rewards, not three
    np.testing.assert_allclose(batch.discounts, [0.125, 0.125, 0.25, 0.5, 0.125, 0.25, 0.5, 0.25, 0.5])
    np.testing.assert_array_equal(batch.obs[:, 0], np.arange(9))


def test_one_step_batches_leave_the_discount_to_the_algorithm() -> None:
    batch = episode_buffer(n_step=1).gather(np.arange(9))
    assert batch.discounts is None
    np.testing.assert_array_equal(batch.rewards, np.arange(1, 10))


def test_n_step_returns_stop_at_the_newest_transition_after_the_ring_wraps() -> None:
    buffer = episode_buffer(n_step=3, capacity=5)  # holds transitions 4-8 in slots 4, 0, 1, 2, 3
    assert buffer.position == 4
    batch = buffer.gather(np.array([2, 3, 4]))  # transitions 7, 8 (the newest) and 4
    np.testing.assert_allclose(batch.rewards, [8 + 0.5 * 9, 9, 5 + 0.5 * 6 + 0.25 * 7])
    np.testing.assert_array_equal(batch.next_obs[:, 0], [9, 9, 7])
    np.testing.assert_allclose(batch.discounts, [0.25, 0.5, 0.125])


def test_marked_episode_end_stops_n_step_returns() -> None:
    buffer = ReplayBuffer(10, obs_dim=1, act_dim=1, seed=0, n_step=3, gamma=0.5)
    for i in range(4):
        buffer.remember(np.full(1, i, np.float32), np.zeros(1, np.float32), 1.0, np.full(1, i + 1, np.float32), False)
        if i == 1:  # e.g. the report's reset at an epoch's end
            buffer.mark_episode_end()
    batch = buffer.gather(np.array([0, 2]))
    np.testing.assert_allclose(batch.rewards, [1.5, 1.5])
    np.testing.assert_array_equal(batch.truncated, [1, 0])
    assert batch.terminated.tolist() == [0, 0]


def test_update_tensors_share_the_batch_memory_and_keep_missing_arrays_none() -> None:
    n_step_batch = episode_buffer(n_step=3).gather(np.arange(9))
    tensors = as_tensors(n_step_batch, torch.device("cpu"))
    assert tensors.weights is None
    np.testing.assert_array_equal(tensors.discounts.numpy(), n_step_batch.discounts)
    tensors.rewards[0] = -1.0  # no copy on the CPU: the update reads the memory's batch itself
    assert n_step_batch.rewards[0] == -1.0
    assert as_tensors(episode_buffer(n_step=1).gather(np.arange(9)), torch.device("cpu")).discounts is None


def test_reweigh_changes_the_rewards_whose_components_are_kept() -> None:
    buffer = ReplayBuffer(capacity=10, obs_dim=3, act_dim=2, seed=0, components=2)
    for i in range(4):
        buffer.remember(np.zeros(3), np.zeros(2), 1.0, np.zeros(3), False, components=(i, 10.0))
    assert buffer.reweigh(np.array([1.0, -0.1])) == 4
    np.testing.assert_allclose(buffer.rewards[:4], [0.0, 1.0, 2.0, 3.0])
    # a memory saved before components were kept: its rewards stay as they were, new ones take part
    old = {key: value for key, value in buffer.state_dict().items() if key != "components"}
    reloaded = ReplayBuffer(capacity=10, obs_dim=3, act_dim=2, seed=0, components=2)
    reloaded.load_state_dict(old)
    reloaded.remember(np.zeros(3), np.zeros(2), 1.0, np.zeros(3), False, components=(1.0, 0.0))
    assert reloaded.reweigh(np.array([2.0, 0.0])) == 1
    np.testing.assert_allclose(reloaded.rewards[:5], [0.0, 1.0, 2.0, 3.0, 3.0])
    # one saved before a later component (upright) was kept: the earlier ones reweigh, the later one is unknown
    wider = ReplayBuffer(capacity=10, obs_dim=3, act_dim=2, seed=0, components=3)
    wider.load_state_dict(buffer.state_dict())
    assert wider.reweigh(np.array([1.0, 0.0, 0.0])) == 4 and wider.reweigh(np.array([0.0, 0.0, 5.0])) == 0
    np.testing.assert_allclose(wider.rewards[:4], [0.0, 2.0, 4.0, 6.0])
