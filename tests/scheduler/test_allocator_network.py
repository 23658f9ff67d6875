"""Network tests of the attention allocator: shapes, masking, permutation equivariance, checkpoints."""

import pytest
import torch

from dual_arm_scheduler.learning.allocator.policy import (
    AllocatorPolicy, PolicyConfig, joint_log_probs, load_policy, observation_from_tensors, save_policy,
    select_actions)

F_TASK, F_DEPOT = 8, 6


def random_obs(batch: int, n: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(batch, n + 1, n + 1, generator=g) > 0.4
    mask[:, n, n] = False                                        # both idle is never allowed
    done = torch.rand(batch, n, generator=g) > 0.7
    mask &= ~torch.cat([done, torch.zeros(batch, 1, dtype=torch.bool)], 1).unsqueeze(2)
    mask &= ~torch.cat([done, torch.zeros(batch, 1, dtype=torch.bool)], 1).unsqueeze(1)
    transit = torch.rand(batch, n + 1, n + 1, generator=g) * 2
    transit[~mask] = float("nan")                                # masked cells may hold nan
    return observation_from_tensors(
        torch.randn(batch, n, F_TASK - 1, generator=g), torch.randn(batch, 2, F_DEPOT, generator=g),
        done, transit, torch.rand(batch, n + 1, n + 1, generator=g) * 2, mask)


def make_policy(**overrides) -> AllocatorPolicy:
    torch.manual_seed(0)
    cfg = dict(f_task=F_TASK, f_depot=F_DEPOT, d_model=32, n_heads=4, d_coop=16, coop_heads=2)
    cfg.update(overrides)
    return AllocatorPolicy(PolicyConfig(**cfg)).eval()


@pytest.mark.parametrize("n", [1, 3, 10, 17])
@pytest.mark.parametrize("variant", [{}, {"coop_encoder": "mlp"}, {"action_generator": "mlp"}])
def test_shapes_and_normalization(n, variant):
    policy = make_policy(**variant)
    obs = random_obs(5, n)
    with torch.no_grad():
        out = policy(obs)
    assert out.joint_logp.shape == (5, (n + 1) ** 2)
    assert out.value.shape == (5,)
    assert torch.isfinite(out.value).all()
    live = obs.mask.flatten(1).any(1)
    total = out.joint_logp.exp().sum(1)
    assert torch.allclose(total[live], torch.ones(int(live.sum())), atol=1e-5)


def test_masked_actions_get_zero_probability_and_are_never_chosen():
    policy = make_policy()
    obs = random_obs(64, 6, seed=3)
    with torch.no_grad():
        out = policy(obs)
    probs = out.joint_logp.exp()
    assert (probs[~obs.mask.flatten(1) & obs.mask.flatten(1).any(1, keepdim=True)] == 0).all()
    for greedy in (True, False):
        actions, flat = select_actions(out.joint_logp, obs.mask, greedy=greedy)
        live = obs.mask.flatten(1).any(1)
        ok = obs.mask[torch.arange(64), actions[:, 0], actions[:, 1]]
        assert bool(ok[live].all())


def test_joint_map_is_outer_product_filtered_by_mask():
    logits_l = torch.tensor([[0.0, 1.0, 2.0]])
    logits_r = torch.tensor([[1.0, 0.0, 0.5]])
    mask = torch.tensor([[[True, False, True], [True, True, False], [False, True, False]]])
    got = joint_log_probs(logits_l, logits_r, mask).exp().view(3, 3)
    outer = torch.softmax(logits_l, -1)[0, :, None] * torch.softmax(logits_r, -1)[0, None, :]
    want = outer * mask[0]
    assert torch.allclose(got, want / want.sum(), atol=1e-6)


def test_fully_masked_state_stays_finite():
    policy = make_policy()
    obs = random_obs(2, 4)
    obs.mask[:] = False
    with torch.no_grad():
        out = policy(obs)
    assert not torch.isnan(out.joint_logp).any()


@pytest.mark.parametrize("variant", [{}, {"coop_encoder": "mlp"}, {"action_generator": "mlp"}])
def test_permuting_tasks_permutes_the_distribution(variant):
    policy = make_policy(**variant)
    n = 7
    obs = random_obs(3, n, seed=5)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(1))
    full = torch.cat([perm, torch.tensor([n])])                  # the idle index stays last
    permuted = type(obs)(task_x=obs.task_x[:, perm], depot_x=obs.depot_x, done=obs.done[:, perm],
                         cell_x=obs.cell_x[:, full][:, :, full], mask=obs.mask[:, full][:, :, full])
    with torch.no_grad():
        a = policy(obs)
        b = policy(permuted)
    want = a.joint_logp.view(3, n + 1, n + 1)[:, full][:, :, full].exp()
    assert torch.allclose(b.joint_logp.view(3, n + 1, n + 1).exp(), want, atol=1e-5)
    assert torch.allclose(a.value, b.value, atol=1e-5)


def test_checkpoint_round_trip(tmp_path):
    policy = make_policy(action_generator="mlp")
    save_policy(policy, tmp_path / "p.pt", meta={"steps": 3})
    loaded, meta = load_policy(tmp_path / "p.pt")
    obs = random_obs(2, 5)
    with torch.no_grad():
        assert torch.equal(policy(obs).joint_logp, loaded(obs).joint_logp)
    assert meta == {"steps": 3}
    with pytest.raises(FileNotFoundError, match="not found"):
        load_policy(tmp_path / "missing.pt")


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="coop_encoder"):
        PolicyConfig(f_task=3, f_depot=3, coop_encoder="transformer")


def test_compaction_drops_done_tasks_and_maps_actions_back():
    from dual_arm_scheduler.learning.allocator.policy import compact_observation, expand_actions

    obs = random_obs(4, 6, seed=8)
    small, index = compact_observation(obs)
    m = int((~obs.done).sum(1).max())
    assert small.mask.shape == (4, m + 1, m + 1) and index.shape == (4, m + 1)
    assert (index[:, -1] == 6).all()
    for b in range(4):
        real = index[b]
        assert torch.equal(small.mask[b], obs.mask[b][real][:, real])
        assert torch.equal(small.cell_x[b], obs.cell_x[b][real][:, real])
        # every undone task survives, in index order
        undone = (~obs.done[b]).nonzero().squeeze(1)
        assert torch.equal(real[:undone.numel()], undone)
    acts = torch.tensor([[0, m], [m, 0], [0, 0], [m, m]])
    assert torch.equal(expand_actions(acts, index)[:, 1][acts[:, 1] == m], torch.tensor([6, 6]))


def test_a_zero_initialized_pair_head_leaves_the_joint_map_unchanged():
    from dual_arm_scheduler.learning.allocator.policy import policy_from_checkpoint

    base = make_policy()
    blob = {"config": {**base.config.__dict__}, "state_dict": base.state_dict()}
    paired = policy_from_checkpoint(blob, pair_scores=True)
    assert paired.config.pair_scores and hasattr(paired, "pair_head")
    obs = random_obs(4, 5)
    with torch.no_grad():
        assert torch.equal(paired(obs).joint_logp, base(obs).joint_logp)


def test_pair_scores_express_a_pairing_the_product_map_cannot():
    """Target: half the mass on (0, 1), half on (2, 3), with (0, 3) and (2, 1) legal too: two pairs
    of a matching. A product p_L(i) p_R(j) with mass on both also puts p_L(0) p_R(3) on (0, 3) and
    p_L(2) p_R(1) on (2, 1) (at best half the mass stays on the target); a score per pair need not."""
    n = 4
    obs = random_obs(1, n, seed=3)
    mask = torch.zeros(1, n + 1, n + 1, dtype=torch.bool)
    for i, j in ((0, 1), (2, 3), (0, 3), (2, 1)):
        mask[0, i, j] = True
    transfer_s = torch.full((1, n + 1, n + 1), 3.0)
    transfer_s[0, 0, 1] = transfer_s[0, 2, 3] = 1.0          # the pairs are cheap: the cells differ
    obs = observation_from_tensors(obs.task_x[..., :-1], obs.depot_x, torch.zeros(1, n, dtype=torch.bool),
                                   torch.ones(1, n + 1, n + 1), transfer_s, mask)
    target = torch.zeros(1, (n + 1) ** 2)
    target[0, 0 * (n + 1) + 1] = target[0, 2 * (n + 1) + 3] = 0.5

    def fitted_mass(pair_scores: bool) -> float:
        policy = make_policy(pair_scores=pair_scores)
        opt = torch.optim.Adam(policy.parameters(), lr=1e-2)
        for _ in range(200):
            logp = policy(obs).joint_logp
            loss = -torch.where(target > 0, target * logp, torch.zeros_like(logp)).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            return float((policy(obs).joint_logp.exp() * (target > 0)).sum())

    assert fitted_mass(False) < 0.55       # the product's best: a = c = 1/2, a quarter on each cell
    assert fitted_mass(True) > 0.95
