"""The learner: sampling is uniform on C, training is deterministic for a seed, the CLI writes a model."""

import numpy as np
import pytest
import torch
from scipy import stats

from learner.sampling import SafeSetPool, boundary_points, inside_mask, neighbourhood
from learner.train import TrainConfig, Trainer, make_barrier, train
from pcbf_verify import get_system, load_model
from pcbf_verify.app.train_cmd import main as train_main
from pcbf_verify.errors import InputError

SMALL = dict(
    iterations=40, init_iterations=10, final_iterations=10, samples=256, pool_size=5000, hidden=(8, 8), log_every=5
)


def test_inside_samples_are_uniform_on_C():
    """Samples kept by rejection are uniform on C: chi-square of cell counts on C's cells (fixed seed)."""
    system = get_system("double_integrator")
    rng = np.random.default_rng(3)
    barrier = make_barrier(system, TrainConfig(hidden=(8,)))
    with torch.no_grad():  # a non-trivial C: delta grows with p
        barrier.mlp.layers[-1].weight.fill_(0.0)
        barrier.mlp.layers[-1].bias.fill_(0.0)
        barrier.mlp.layers[0].weight.zero_()
        barrier.mlp.layers[0].weight[:, 0] = 1.0
        barrier.mlp.layers[-1].weight[0, 0] = 0.9
    pool = SafeSetPool(system, 60_000, rng)
    x, vals = pool.xt, pool.values  # the pool: i.i.d. uniform on S; steps draw subsets of it
    keep = inside_mask(barrier, x, vals["h"]).numpy()
    pts = x.numpy()[keep]
    assert 0.2 < keep.mean() < 0.95
    # Cells of a 10x10 grid lying entirely in C (checked on a fine sub-grid) must get equal counts.
    edges = np.linspace(-5, 5, 11)
    full = []
    for i in range(10):
        for j in range(10):
            sub = np.stack(
                np.meshgrid(np.linspace(edges[i], edges[i + 1], 8), np.linspace(edges[j], edges[j + 1], 8)), -1
            ).reshape(-1, 2)
            if np.all(barrier.h(sub) >= 0):
                full.append((i, j))
    assert len(full) >= 20
    counts, _, _ = np.histogram2d(pts[:, 0], pts[:, 1], bins=[edges, edges])
    observed = np.array([counts[i, j] for i, j in full])
    result = stats.chisquare(observed)
    assert result.pvalue > 1e-3, result
    # and nothing outside C is kept
    assert np.all(barrier.h(pts) >= -1e-12)


def test_boundary_points_lie_on_the_boundary():
    system = get_system("double_integrator")
    config = TrainConfig(**SMALL)
    trainer = Trainer(system, config)
    with torch.no_grad():
        trainer.barrier.mlp.layers[-1].bias.fill_(0.5)
    x, _ = boundary_points(trainer.barrier, trainer.pool, 200, torch.Generator().manual_seed(1))
    assert len(x) > 0
    assert np.max(np.abs(trainer.barrier.h(x.numpy()))) < 1e-4


def test_neighbourhood_clouds_wrap_periodic_states_and_clip_the_others():
    """A cloud around a heading near pi goes round to -pi (not piled up at pi); other states stay in X."""
    system = get_system("dubins_car")
    i = system.periodic.index(True)
    centre = (system.lo + system.hi) / 2
    centre[i] = system.hi[i] - 0.01
    cloud = neighbourhood(centre[None], system, 4000, 0.05, np.random.default_rng(0))
    assert cloud.shape == (4001, system.n)
    assert np.all((cloud >= system.lo) & (cloud <= system.hi))
    heading = cloud[1:, i]
    assert np.mean(heading < system.lo[i] + 1.0) > 0.3  # wrapped round: well over a third near -pi
    assert np.mean(heading >= system.hi[i] - 1e-12) < 0.01  # none piled up on the edge
    # the circular distance to the centre is what the Gaussian drew (sd 0.05 of the 2 pi width)
    gap = np.angle(np.exp(1j * (heading - centre[i])))
    assert abs(np.std(gap) / (0.05 * 2 * np.pi) - 1) < 0.1
    assert np.array_equal(cloud[0], centre)  # the point itself comes first, unchanged


def test_first_layer_starts_at_zero_on_states_that_never_reach_h_only():
    """The ring road's position along the road (periodic: its sin and cos columns) starts at zero weight; every other
    column, and every column of a system whose states all reach h, keeps its random start (the same draws)."""
    ring = get_system("examples.user_systems:ring_road")
    assert ring.relevant_states == (1, 2)
    torch.manual_seed(0)
    zeroed = make_barrier(ring, TrainConfig(hidden=(8,))).mlp.layers[0].weight.detach()
    torch.manual_seed(0)
    plain = make_barrier(ring, TrainConfig(hidden=(8,), zero_unreached=False)).mlp.layers[0].weight.detach()
    assert zeroed.shape == (8, 5)  # sin s, cos s, y, sin psi, cos psi
    assert torch.all(zeroed[:, :2] == 0) and torch.all(plain[:, :2] != 0)
    assert torch.equal(zeroed[:, 2:], plain[:, 2:])
    dubins = get_system("dubins_car")
    torch.manual_seed(0)
    a = make_barrier(dubins, TrainConfig(hidden=(8,))).mlp.layers[0].weight.detach()
    torch.manual_seed(0)
    b = make_barrier(dubins, TrainConfig(hidden=(8,), zero_unreached=False)).mlp.layers[0].weight.detach()
    assert torch.equal(a, b) and torch.all(a != 0)


def test_output_bias_starts_the_network_at_that_value_and_only_the_bias_changes():
    """--output-bias b: the linear output layer's bias starts at b (default 0), so MLP starts near b everywhere and
    C near {h >= b^2}; every weight is the same draw; a non-finite b is refused."""
    system = get_system("examples.user_systems:point_mass")
    torch.manual_seed(0)
    plain = make_barrier(system, TrainConfig(hidden=(8,)))
    torch.manual_seed(0)
    biased = make_barrier(system, TrainConfig(hidden=(8,), output_bias=0.2))
    assert plain.weights()[-1][1].tolist() == [0.0] and biased.weights()[-1][1].tolist() == [0.2]
    for (wa, ba), (wb, bb) in zip(plain.weights()[:-1], biased.weights()[:-1]):
        assert np.array_equal(wa, wb) and np.array_equal(ba, bb)
    assert np.array_equal(plain.weights()[-1][0], biased.weights()[-1][0])
    x = torch.as_tensor(system.sample_box(np.random.default_rng(0), 2000))
    with torch.no_grad():
        np.testing.assert_allclose((biased.network(x) - plain.network(x)).numpy(), 0.2, atol=1e-12)
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError, match="output_bias"):
            TrainConfig(output_bias=bad)


def test_same_seed_same_weights_and_different_seed_differs():
    system = get_system("double_integrator")
    a, _ = train(system, TrainConfig(seed=5, **SMALL))
    b, _ = train(system, TrainConfig(seed=5, **SMALL))
    c, _ = train(system, TrainConfig(seed=6, **SMALL))
    for (wa, ba), (wb, bb) in zip(a.weights(), b.weights()):
        assert np.array_equal(wa, wb) and np.array_equal(ba, bb)
    assert any(not np.array_equal(wa, wc) for (wa, _), (wc, _) in zip(a.weights(), c.weights()))


@pytest.mark.parametrize("method,sampling", [("pareto", "inside"), ("linear", "boundary")])
def test_history_records_losses_regions_and_volume(method, sampling):
    system = get_system("inverted_pendulum")
    _, history = train(system, TrainConfig(method=method, sampling=sampling, **SMALL))
    h = history.to_dict()
    assert len(h["loss_vol"]) == len(h["loss_feas"]) == len(h["region"]) == len(h["volume_fraction"]) > 3
    assert all(np.isfinite(h["loss_vol"])) and all(0 <= f <= 1 for f in h["volume_fraction"])
    regions = set(h["region"])
    assert 3 in regions  # the feasibility-first finish
    if method == "pareto":
        assert regions & {-1, 0, 1}
    else:
        assert 2 in regions and not regions & {-1, 0, 1}


def test_hard_set_enters_the_feasibility_loss():
    system = get_system("double_integrator")
    trainer = Trainer(system, TrainConfig(**SMALL))
    _, before, _ = trainer.losses()
    bad = np.array([[4.5, 3.0], [-4.5, -3.0]])  # near the wall, moving into it: c < 0 there while in C
    trainer.add_hard_points(np.repeat(bad, 200, axis=0))
    _, after, _ = trainer.losses()
    assert float(after.detach()) > float(before.detach())


def test_feasibility_loss_is_per_sample_of_s_so_a_smaller_c_weighs_less():
    """L_feas per sample of S (feasibility_per="S") is L_feas per sample of C (the default) times C's fraction of
    S's samples; the feasibility-first steps keep it per sample of C."""
    system = get_system("dubins_car")
    losses = {}
    for per, phase in (("S", "pareto"), ("C", "pareto"), ("S", "feasibility")):
        trainer = Trainer(system, TrainConfig(**SMALL, feasibility_per=per))
        with torch.no_grad():
            trainer.barrier.mlp.layers[-1].bias.fill_(0.5)  # C = {h >= 0.25}: a part of S
        _, loss_feas, stats = trainer.losses(phase)
        losses[per, phase] = (float(loss_feas.detach()), stats["volume_fraction"])
    (per_s, fraction), (per_c, _) = losses["S", "pareto"], losses["C", "pareto"]
    assert 0.05 < fraction < 0.95 and per_c > 0
    assert per_s == pytest.approx(per_c * fraction, rel=1e-9)
    assert losses["S", "feasibility"][0] == pytest.approx(per_c, rel=1e-9)


def test_train_cli_writes_a_loadable_model(tmp_path, capsys):
    out = tmp_path / "m.pt"
    code = train_main(
        [
            "double_integrator",
            "-o",
            str(out),
            "--iterations",
            "30",
            "--init-iterations",
            "5",
            "--final-iterations",
            "5",
            "--samples",
            "128",
            "--hidden",
            "8,8",
            "--quiet",
        ]
    )
    assert code == 0
    model = load_model(out)
    assert model.training["iterations"] == 30 and len(model.history["loss_vol"]) > 0
    assert "pcbf-train" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["no_such_system", "-o", "x.pt"],
        ["double_integrator", "-o", "x.pt", "--iterations", "0"],
        ["double_integrator", "-o", "x.pt", "--hidden", "a,b"],
        ["double_integrator"],
        ["double_integrator", "-o", "x.pt", "--gamma", "-1"],
    ],
)
def test_train_cli_bad_input_exit_2(argv, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = train_main(argv)
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]
    assert not (tmp_path / "x.pt").exists()


def test_config_rejects_nonsense():
    with pytest.raises(ValueError):
        TrainConfig(method="magic")
    for bad in ({"output": "relu"}, {"output_start": 0.0}, {"output_start": float("nan")}, {"output_start": 2.0}):
        with pytest.raises(ValueError):
            TrainConfig(**bad)


def test_softplus_output_starts_small_and_positive_everywhere():
    """The softplus output layer: MLP = softplus(...) starts at about output_start at every state, never 0."""
    system = get_system("double_integrator")
    barrier = make_barrier(system, TrainConfig(hidden=(16, 16), output="softplus", output_start=0.05))
    assert barrier.output == "softplus"
    x = system.sample_box(np.random.default_rng(4), 5000)
    net = barrier.network(torch.as_tensor(x)).detach().numpy()
    assert np.all(net > 0) and 0.02 < net.min() <= net.max() < 0.12
    plain = make_barrier(system, TrainConfig(hidden=(16, 16)))  # the default: the plain layer, starting at 0
    assert plain.output == "linear" and float(plain.mlp.layers[-1].bias.detach().abs().max()) == 0.0
    with pytest.raises(InputError):
        get_system("double_integrator", {"no_such_param": 1.0})


def test_exit_term_pushes_violators_out_even_where_the_network_is_zero():
    """At violating points where MLP = 0 (C touches S there), h_theta = h - MLP^2 has zero gradient in theta.

    The exit term, written as sqrt(h) - |MLP|, must still move the network there; the
    reference is torch's gradient of the plain form max(0, h_theta), which is exactly zero.
    """
    from learner.losses import feasibility_terms

    system = get_system("double_integrator")
    barrier = make_barrier(system, TrainConfig(**SMALL))
    with torch.no_grad():
        for layer in barrier.mlp.layers:
            layer.weight.zero_()
            layer.bias.zero_()
        barrier.mlp.layers[-1].bias.fill_(1e-12)  # MLP = 1e-12 everywhere: C = S up to rounding
    x = torch.tensor([[4.5, 3.0], [-4.5, -3.0]], dtype=torch.float64)  # in S, moving into its wall: c < 0
    values = {k: torch.as_tensor(v) for k, v in system.evaluate(x.numpy()).items()}
    params = list(barrier.mlp.parameters())
    hinge, counted, c = feasibility_terms(barrier, x, values, margin=0.0, exit_weight=1.0)
    assert bool(counted.all()) and bool((c < 0).all())
    grads = torch.autograd.grad(hinge.sum(), params, allow_unused=True)
    exit_norm = sum(float(g.abs().sum()) for g in grads if g is not None)
    _, h_theta = barrier.condition_torch(x, values, create_graph=True)
    plain = torch.autograd.grad(torch.relu(h_theta).sum(), params, allow_unused=True)
    plain_norm = sum(float(g.abs().sum()) for g in plain if g is not None)
    assert plain_norm < 1e-10 < 1e-3 < exit_norm


def test_volume_loss_keeps_a_gradient_where_c_is_empty():
    """With the clamp, points with delta far above h + clamp still pull delta down (by the leak), so C can regrow."""
    from learner.losses import volume_loss

    system = get_system("double_integrator")
    barrier = make_barrier(system, TrainConfig(**SMALL))
    with torch.no_grad():
        barrier.mlp.layers[-1].bias.fill_(3.0)  # delta ~ 9 >> h + 0.05 everywhere: C is empty
    x = torch.as_tensor(system.sample_box(np.random.default_rng(0), 200))
    h = torch.as_tensor(system.h_values(x.numpy()))
    assert bool((h - barrier.delta(x) < 0).all())
    bias = barrier.mlp.layers[-1].bias
    (g_leak,) = torch.autograd.grad(volume_loss(barrier, x, h, 0.05, 0.01), [bias])
    (g_hard,) = torch.autograd.grad(volume_loss(barrier, x, h, 0.05, 0.0), [bias])
    assert float(g_hard.abs().sum()) == 0.0
    assert float(g_leak.sum()) > 0  # descending it lowers the bias, so delta falls toward h


def test_volume_loss_in_network_units_charges_the_network_and_caps_at_sqrt_h():
    """units="network": mean |MLP|, capped at sqrt(h + clamp) (plus the leak beyond), the exit term's units."""
    from learner.losses import volume_loss

    system = get_system("double_integrator")
    barrier = make_barrier(system, TrainConfig(**SMALL))
    x = torch.as_tensor(system.sample_box(np.random.default_rng(0), 200))
    h = torch.as_tensor(system.h_values(x.numpy()))
    with torch.no_grad():
        m = barrier.network(x).abs()
        assert float(volume_loss(barrier, x, units="network")) == pytest.approx(float(m.mean()))
        barrier.mlp.layers[-1].bias.fill_(3.0)  # |MLP| ~ 3 > sqrt(h + 0.05) everywhere
        m = barrier.network(x).abs()
        cap = torch.sqrt(torch.clamp(h + 0.05, min=0.0))
        want = (cap + 0.01 * (m - cap)).mean()
        assert float(volume_loss(barrier, x, h, 0.05, 0.01, units="network")) == pytest.approx(float(want))


def test_collapse_of_c_restarts_from_a_fresh_network_at_a_lower_lr(monkeypatch):
    """An emptied C restarts training (a fresh network, lr x 0.3), at most collapse_restarts times."""
    import learner.train as train_module

    starts = []
    real_make = train_module.make_barrier

    def recording_make(system, config):
        barrier = real_make(system, config)
        starts.append({k: v.clone() for k, v in barrier.mlp.state_dict().items()})
        return barrier

    monkeypatch.setattr(train_module, "make_barrier", recording_make)
    system = get_system("double_integrator")
    trainer = Trainer(system, TrainConfig(**{**SMALL, "collapse_steps": 3, "collapse_restarts": 2}))
    real_step = trainer.step
    trainer.step = lambda phase: {**real_step(phase), "volume_fraction": 0.0}  # every step: "no sample in C"
    first = trainer.barrier
    trainer.run()
    lr0 = TrainConfig().lr
    assert trainer.barrier is not first
    assert [r[0] for r in trainer.history.restarts] == [3, 3]
    assert trainer.history.restarts[0][1] == pytest.approx(lr0 * 0.3)
    assert trainer.history.restarts[1][1] == pytest.approx(lr0 * 0.09)
    assert trainer.lr == pytest.approx(lr0 * 0.09)
    assert trainer.config.lr == lr0  # the configuration is what was configured
    assert trainer.step_count == SMALL["iterations"]  # the last attempt ran to the end: no restart was left
    assert len(trainer.history.iteration) and trainer.history.iteration[0] == 1  # curves of the last attempt only
    # Each attempt starts from a new draw (the k-th from seed + 1000 k), so a collapse is not replayed ...
    assert len(starts) == 3
    assert not any(torch.equal(starts[i]["layers.0.weight"], starts[j]["layers.0.weight"])
                   for i in range(3) for j in range(i))
    # ... and the draws are the seed's: a second run starts its attempts from the same three networks.
    again = Trainer(system, TrainConfig(**{**SMALL, "collapse_steps": 3, "collapse_restarts": 2}))
    real_again = again.step
    again.step = lambda phase: {**real_again(phase), "volume_fraction": 0.0}
    again.run()
    assert len(starts) == 6
    assert all(torch.equal(starts[i][k], starts[i + 3][k]) for i in range(3) for k in starts[i])


def _dipping_trainer(first_quality, second_quality, dip=0.1, **overrides):
    """A trainer whose first attempt reports C at ``dip`` of S for every step, with stubbed end qualities."""
    system = get_system("double_integrator")
    trainer = Trainer(system, TrainConfig(**{**SMALL, "collapse_steps": 3, **overrides}))
    real_step = trainer.step
    attempt = {"n": 0}
    trainer.step = lambda phase: {**real_step(phase), **({"volume_fraction": dip} if attempt["n"] == 0 else {})}
    qualities = iter([first_quality, second_quality])

    def quality(count=20_000):
        attempt["n"] += 1
        return next(qualities)

    trainer.quality = quality
    return trainer


def test_a_dip_trains_a_second_candidate_and_keeps_the_larger_c():
    """C low but not empty (a dip) does not abort: training ends, a restart trains, the larger C is kept."""
    trainer = _dipping_trainer((0.40, 0.0), (0.55, 0.0005))
    first = trainer.barrier
    trainer.run()
    kinds = [e["kind"] for e in trainer.history.collapses]
    assert kinds == ["dip", "choice"]
    assert trainer.history.restarts == [[SMALL["iterations"], pytest.approx(TrainConfig().lr * 0.3)]]
    assert trainer.barrier is not first and trainer.lr == pytest.approx(TrainConfig().lr * 0.3)
    assert "the restart's" in trainer.history.collapses[-1]["message"]
    assert trainer.step_count == SMALL["iterations"]


@pytest.mark.parametrize("second", [(0.30, 0.0), (0.55, 0.05), (0.44, 0.0025)])
def test_a_dip_keeps_the_first_candidate_unless_the_second_is_larger_and_no_worse(second):
    trainer = _dipping_trainer((0.40, 0.0), second)
    first, first_optimizer = trainer.barrier, trainer.optimizer
    trainer.run()
    # Everything the first run left is back: its network, optimizer, lr, curves; the record keeps both attempts.
    assert trainer.barrier is first and trainer.optimizer is first_optimizer
    assert trainer.lr == TrainConfig().lr and trainer.step_count == SMALL["iterations"]
    assert [e["kind"] for e in trainer.history.collapses] == ["dip", "choice"]
    assert len(trainer.history.restarts) == 1 and "the first" in trainer.history.collapses[-1]["message"]
    assert trainer.history.iteration[0] == 1
    assert trainer.homotopy == 1.0 and trainer.adapted()["input_homotopy"] == 1.0  # the first's, restored


def test_a_dips_second_candidate_trains_with_the_input_homotopy():
    """The second candidate starts with U scaled by dip_homotopy, falling to U over the homotopy's span; kept, it
    keeps the homotopy in ``adapted``.  A larger candidate that violates more than max(first's, 0.2 %) is refused
    even when it is much larger (the Dubins car's seed 0: 58.6 % of S with 7.46 % violating against 6.0 %, 1.50 %)."""
    trainer = _dipping_trainer((0.40, 0.0), (0.55, 0.0005))
    scales = []
    step = trainer.step
    trainer.step = lambda phase: (scales.append(trainer.input_scale()), step(phase))[1]
    trainer.run()
    assert "the restart's" in trainer.history.collapses[-1]["message"]
    assert "input homotopy 1 -> 2" in trainer.history.collapses[0]["message"]
    first_run, second_run = scales[:SMALL["iterations"]], scales[SMALL["iterations"]:]
    assert set(first_run) == {1.0} and second_run[0] == pytest.approx(2.0) and second_run[-1] == 1.0
    assert all(a >= b for a, b in zip(second_run, second_run[1:]))
    assert trainer.homotopy == 2.0 and trainer.adapted()["input_homotopy"] == 2.0
    off = _dipping_trainer((0.40, 0.0), (0.55, 0.0005), dip_homotopy=1.0)
    off.run()
    assert off.homotopy == 1.0 and "homotopy" not in off.history.collapses[0]["message"]
    much_larger = _dipping_trainer((0.060, 0.0150), (0.586, 0.0746))
    much_larger.run()
    assert "the first" in much_larger.history.collapses[-1]["message"] and much_larger.homotopy == 1.0
    with pytest.raises(ValueError):
        TrainConfig(dip_homotopy=0.5)


def test_no_dip_candidate_without_a_restart_left_or_above_the_dip_fraction():
    trainer = _dipping_trainer((0.40, 0.0), (0.55, 0.0), collapse_restarts=0)
    trainer.run()
    assert trainer.history.restarts == [] and trainer.history.collapses == []
    trainer = _dipping_trainer((0.40, 0.0), (0.55, 0.0), dip=0.2)  # above the default dip_fraction 0.15
    trainer.run()
    assert trainer.history.restarts == [] and trainer.history.collapses == []


def test_quality_counts_c_and_its_violations_on_the_pool():
    system = get_system("double_integrator")
    trainer = Trainer(system, TrainConfig(**SMALL))
    share, violating = trainer.quality(2000)
    x, v = trainer.pool.take(torch.arange(2000))
    c, h_theta = trainer.barrier.condition_torch(x, v)
    inside = (h_theta >= 0).detach()
    assert share == pytest.approx(float(inside.double().mean()))
    assert violating == pytest.approx(float(((c < 0) & inside).sum()) / max(int(inside.sum()), 1))
    assert 0.5 < share <= 1.0  # a fresh network: C is most of S


def test_no_restart_when_c_never_empties():
    system = get_system("double_integrator")
    trainer = Trainer(system, TrainConfig(**SMALL))
    trainer.run()
    assert trainer.history.restarts == []
    assert trainer.lr == trainer.config.lr == TrainConfig().lr
