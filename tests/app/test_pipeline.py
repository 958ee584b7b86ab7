"""The learn-verify loop end to end on a small budget, its bookkeeping, determinism and resume."""

import numpy as np
import pytest
import torch

from certify.results import CheckResult, Counterexample
from learner.train import TrainConfig
from pcbf_verify import get_system, load_model
from pcbf_verify.app.loop import LoopConfig, run_loop
from pcbf_verify.barrier import NeuralBarrier

SMALL = dict(iterations=300, init_iterations=60, final_iterations=40, samples=512, pool_size=20_000, hidden=(16, 16))
FAST_LOOP = dict(fast_grid=120, starts=4, proof_max_seconds=5.0, finetune_iterations=60)


def _weights(barrier):
    return [t.detach().clone() for t in barrier.mlp.state_dict().values()]


@pytest.fixture(scope="module")
def loop_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("loop") / "m.pt"
    system = get_system("double_integrator")
    result = run_loop(system, TrainConfig(**SMALL), LoopConfig(rounds=3, **FAST_LOOP), out, verbose=False)
    return system, result, out


def test_rounds_are_recorded_in_the_model_file(loop_run):
    system, result, out = loop_run
    model = load_model(out)
    rounds = model.payload["loop"]["rounds"]
    assert len(rounds) == len(result.rounds) >= 1
    for r in rounds:
        assert {"round", "area_C", "coverage", "min_margin", "counterexamples", "seconds", "proof"} <= set(r)
        assert r["coverage"] is None or 0 <= r["coverage"] <= 1


def test_counterexamples_of_one_round_are_gone_in_the_next(loop_run):
    system, result, out = loop_run
    # Re-run the same (deterministic) loop round by round and evaluate the previous round's points.
    seen = [r for r in result.rounds if r.counterexample_points]
    if not seen or seen[0] is result.rounds[-1]:
        pytest.skip("the small loop found no counterexample before its last round")
    first = seen[0]
    nxt = result.rounds[first.round + 1]
    assert first.round + 1 == nxt.round
    # The loop's final network has seen the hard set; the old counterexamples must now satisfy the claim.
    model = load_model(out)
    model.barrier.mlp.load_state_dict(model.payload["current_state_dict"])
    ev = model.barrier.evaluate(np.array(first.counterexample_points))
    fixed = (ev["h_theta"] < 0) | (ev["c"] >= 0)
    assert fixed.mean() >= 0.9, (first.counterexamples, ev)


def test_a_certified_result_satisfies_the_kernel_bound(loop_run):
    """Any set certified on the double integrator lies inside the analytic kernel (grid check)."""
    system, result, out = loop_run
    if not result.certified:
        pytest.skip("the small loop did not certify")
    g = np.linspace(-6, 6, 301)
    P, V = np.meshgrid(g, g, indexing="ij")
    x = np.stack([P.ravel(), V.ravel()], 1)
    inside = load_model(out).h(x) >= 0
    assert not np.any(inside & ~system.kernel(x))


def test_loop_is_deterministic_and_resumes(tmp_path):
    system = get_system("inverted_pendulum")
    cfg = dict(iterations=120, init_iterations=30, final_iterations=20, samples=256, pool_size=5000, hidden=(8, 8))
    loop = dict(fast_grid=60, starts=2, proof_max_seconds=2.0, finetune_iterations=20)
    a = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=2, **loop), tmp_path / "a.pt", verbose=False)
    b = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=1, **loop), tmp_path / "b.pt", verbose=False)
    if a.certified or b.certified:
        pytest.skip("certified too early to compare a resumed run")
    resumed = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=1, **loop), tmp_path / "b.pt", resume=True, verbose=False)
    assert [r.round for r in resumed.rounds] == [0, 1]
    for wa, wb in zip(_weights(a.barrier), _weights(resumed.barrier)):
        assert torch.equal(wa, wb)
    c = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=2, **loop), tmp_path / "c.pt", verbose=False)
    for wa, wc in zip(_weights(a.barrier), _weights(c.barrier)):
        assert torch.equal(wa, wc)


def test_a_resumed_run_keeps_the_softplus_output_layer_of_its_file(tmp_path):
    """The output layer, like the widths, comes from the file: a run resumed without --output-layer softplus goes on
    with the softplus network it saved, step for step as the uninterrupted run."""
    system = get_system("inverted_pendulum")
    cfg = dict(iterations=120, init_iterations=30, final_iterations=20, samples=256, pool_size=5000, hidden=(8, 8))
    loop = dict(fast_grid=60, starts=2, proof_max_seconds=2.0, finetune_iterations=20)
    a = run_loop(system, TrainConfig(output="softplus", **cfg), LoopConfig(rounds=2, **loop), tmp_path / "a.pt",
                 verbose=False)
    b = run_loop(system, TrainConfig(output="softplus", **cfg), LoopConfig(rounds=1, **loop), tmp_path / "b.pt",
                 verbose=False)
    if a.certified or b.certified:
        pytest.skip("certified too early to compare a resumed run")
    resumed = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=1, **loop), tmp_path / "b.pt", resume=True,
                       verbose=False)
    assert resumed.barrier.output == "softplus" and load_model(tmp_path / "b.pt").barrier.output == "softplus"
    for wa, wb in zip(_weights(a.barrier), _weights(resumed.barrier)):
        assert torch.equal(wa, wb)


def test_a_resumed_run_with_the_input_homotopy_goes_on_where_it_stopped(tmp_path):
    """With --input-homotopy > 1 the fine-tunes after a resume see U itself, as the uninterrupted run's do (the step
    counter and the homotopy factor are restored from training.adapted), and the history's steps go on."""
    system = get_system("inverted_pendulum")
    cfg = dict(iterations=120, init_iterations=30, final_iterations=20, samples=256, pool_size=5000, hidden=(8, 8),
               input_homotopy=2.0)
    loop = dict(fast_grid=60, starts=2, proof_max_seconds=2.0, finetune_iterations=20)
    a = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=2, **loop), tmp_path / "a.pt", verbose=False)
    b = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=1, **loop), tmp_path / "b.pt", verbose=False)
    if a.certified or b.certified:
        pytest.skip("certified too early to compare a resumed run")
    assert load_model(tmp_path / "b.pt").training["adapted"]["steps"] > 0
    resumed = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=1, **loop), tmp_path / "b.pt", resume=True,
                       verbose=False)
    for wa, wb in zip(_weights(a.barrier), _weights(resumed.barrier)):
        assert torch.equal(wa, wb)
    steps = load_model(tmp_path / "b.pt").history["iteration"]
    assert steps == sorted(steps) and steps == load_model(tmp_path / "a.pt").history["iteration"]


def test_best_certified_model_is_never_replaced_by_a_worse_one(tmp_path):
    """Round 0 certifies a large set, round 1 a smaller one, round 2 fails: the file keeps round 0."""
    system = get_system("double_integrator")
    snapshots = []
    checks = _fake_checks(iter([(True, 50.0), (True, 40.0), (False, 55.0)]), snapshots)
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    result = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=3, fast_grid=10, starts=1, finetune_iterations=5, expand_iterations=5,
                                                             grow_rounds=2, grow_scales=()),
                      tmp_path / "m.pt", verbose=False, checks=checks)
    assert result.certified
    for got, want in zip(_weights(result.barrier), snapshots[0]):
        assert torch.equal(got, want)
    saved = load_model(tmp_path / "m.pt")
    for got, want in zip(_weights(saved.barrier), snapshots[0]):
        assert torch.equal(got, want)
    assert saved.payload["loop"]["best"]["round"] == 0
    assert "area of C 50.000" in result.summary_line()


def test_the_hard_set_gets_its_own_exit_weight():
    """Samples keep exit_weight; the loop's counterexamples (the hard set) are trained with hard_exit_weight."""
    from learner.train import Trainer

    system = get_system("double_integrator")
    cfg = TrainConfig(iterations=10, init_iterations=2, final_iterations=2, samples=64, pool_size=500, hidden=(4,),
                      exit_weight=0.7, hard_exit_weight=0.1)
    trainer = Trainer(system, cfg, hard_set=np.array([[1.0, 2.0], [-1.0, 0.5]]))
    x_s, v_s = trainer.pool.subset(cfg.samples, trainer.generator)
    batches = trainer._feasibility_batches(x_s, v_s)
    assert [w for _, _, w in batches] == [0.7, 0.1]
    assert torch.equal(batches[1][0], trainer.hard_x)
    with pytest.raises(ValueError):
        TrainConfig(hard_exit_weight=-1.0)


def test_scaled_copy_contains_c_and_keeps_the_original():
    """h - s^2 MLP^2 >= h - MLP^2 for s < 1: the scaled set contains C; the original network is untouched."""
    system = get_system("double_integrator")
    barrier = load_model("reports/double_integrator/model.pt").barrier
    before = _weights(barrier)
    g = np.linspace(-6, 6, 121)
    P, V = np.meshgrid(g, g, indexing="ij")
    x = np.stack([P.ravel(), V.ravel()], 1)
    h0 = barrier.h(x)
    scaled = barrier.scaled_copy(0.9)
    h1 = scaled.h(x)
    assert np.all(h1 >= h0 - 1e-12)
    assert np.count_nonzero(h1 >= 0) > np.count_nonzero(h0 >= 0)
    net0 = barrier.network(torch.as_tensor(x)).detach().numpy()
    assert np.allclose(scaled.network(torch.as_tensor(x)).detach().numpy(), 0.9 * net0, atol=1e-12)
    for a, b in zip(before, _weights(barrier)):
        assert torch.equal(a, b)
    assert system.name == barrier.system.name


def test_scaled_copy_of_a_softplus_output_is_smaller_everywhere():
    """A softplus output is scaled through its bias (softplus(y + ln s)): smaller at every state, so the set
    contains C, and where the output is small it is s times the output."""
    system = get_system("double_integrator")
    torch.manual_seed(2)
    barrier = NeuralBarrier(system, hidden=(16, 16), output="softplus")
    with torch.no_grad():
        barrier.mlp.layers[-1].bias.fill_(-8.0)  # softplus ~ e^y there
    x = system.sample_box(np.random.default_rng(3), 2000)
    net0 = barrier.network(torch.as_tensor(x)).detach().numpy()
    scaled = barrier.scaled_copy(0.9)
    net1 = scaled.network(torch.as_tensor(x)).detach().numpy()
    assert np.all(net1 < net0) and np.all(net1 > 0)
    np.testing.assert_allclose(net1, 0.9 * net0, rtol=1e-3)
    assert np.all(scaled.h(x) >= barrier.h(x))
    assert scaled.output == "softplus"


def _fake_checks(outcomes, seen):
    """A round_checks stand-in (run_loop's ``checks``): each call takes (certified?, area) from ``outcomes`` and records the network."""

    def fake(barrier, loop, seed):
        ok, area = next(outcomes)
        seen.append(_weights(barrier))
        grid = CheckResult("grid", "passed" if ok else "failed", "", 0.0,
                           {"area_C": area, "coverage": area / 59.63, "min_margin": 0.1, "points_in_C": 1000})
        if ok:
            return grid, grid, CheckResult("proof", "passed", "", 0.0, {"undecided_boxes": 0}), CheckResult("edge", "passed", "", 0.0), []
        return grid, grid, None, None, [Counterexample([4.0, 3.0], 0.1, -0.5, "grid", True)]

    return fake


def test_growth_by_scaling_keeps_the_first_scale_that_certifies(tmp_path):
    """Round 0 certifies; scale 0.9 is refuted, 0.95 certifies a larger set: the file holds the 0.95-scaled network."""
    system = get_system("double_integrator")
    seen = []
    checks = _fake_checks(iter([(True, 50.0), (False, 53.0), (True, 52.0)]), seen)
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    result = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=3, fast_grid=10, starts=1, grow_rounds=0, grow_scales=(0.95, 0.9, 0.99)),
                      tmp_path / "m.pt", verbose=False, checks=checks)
    assert [(r.kind, r.certified) for r in result.rounds] == [("round", True), ("scale 0.9", False), ("scale 0.95", True)]
    assert [r.round for r in result.rounds] == [0, 1, 2]
    # The tries scale the certified network's last layer; the file holds the certified 0.95 try.
    w_last, b_last = seen[0][-2], seen[0][-1]
    assert torch.allclose(seen[1][-2], 0.9 * w_last) and torch.allclose(seen[2][-1], 0.95 * b_last)
    saved = load_model(tmp_path / "m.pt")
    for got, want in zip(_weights(saved.barrier), seen[2]):
        assert torch.equal(got, want)
    assert saved.payload["loop"]["best"]["round"] == 2
    assert [r["kind"] for r in saved.payload["loop"]["rounds"]] == ["round", "scale 0.9", "scale 0.95"]
    assert "after 1 round and 2 scale checks" in result.summary_line()


def test_growth_by_scaling_tries_again_while_the_smallest_scale_certifies(tmp_path):
    """0.9 certifies at once, so the scales are tried again on the 0.9-scaled network: 0.81 is refuted,
    0.855 certifies and is kept; the pass that certified with its second try is the last."""
    system = get_system("double_integrator")
    seen = []
    checks = _fake_checks(iter([(True, 50.0), (True, 52.0), (False, 55.0), (True, 54.0)]), seen)
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    result = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=3, fast_grid=10, starts=1, grow_rounds=0, grow_scales=(0.95, 0.9)),
                      tmp_path / "m.pt", verbose=False, checks=checks)
    assert [(r.kind, r.certified) for r in result.rounds] == [
        ("round", True), ("scale 0.9", True), ("scale 0.81", False), ("scale 0.855", True)]
    w_last = seen[0][-2]
    assert torch.allclose(seen[2][-2], 0.81 * w_last) and torch.allclose(seen[3][-2], 0.855 * w_last)
    saved = load_model(tmp_path / "m.pt")
    assert saved.payload["loop"]["best"]["round"] == 3
    assert torch.allclose(_weights(saved.barrier)[-2], 0.855 * w_last)
    once = _fake_checks(iter([(True, 50.0), (True, 52.0)]), [])
    result = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=3, fast_grid=10, starts=1, grow_rounds=0, grow_scales=(0.9,),
                                                             grow_passes=1), tmp_path / "n.pt", verbose=False, checks=once)
    assert [r.kind for r in result.rounds] == ["round", "scale 0.9"]  # one pass only
    with pytest.raises(ValueError):
        LoopConfig(grow_passes=-1)


def test_the_training_margin_grows_slowly_first_then_faster(tmp_path):
    """After each uncertified round the margin grows by margin_growth, from the slow_margin_rounds-th on by
    late_margin_growth (the record holds the margin each round was trained with)."""
    system = get_system("double_integrator")
    checks = _fake_checks(iter([(False, 50.0)] * 4), [])
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    loop = LoopConfig(rounds=4, fast_grid=10, starts=1, finetune_iterations=2, margin_growth=1.1, late_margin_growth=1.5,
                      slow_margin_rounds=2)
    result = run_loop(system, TrainConfig(**cfg), loop, tmp_path / "m.pt", verbose=False, checks=checks)
    m0 = TrainConfig(**cfg).margin
    assert [r.train_margin for r in result.rounds] == pytest.approx([m0, 1.1 * m0, 1.21 * m0, 1.815 * m0])
    for bad in (dict(margin_growth=0.9), dict(late_margin_growth=0.5), dict(slow_margin_rounds=-1)):
        with pytest.raises(ValueError):
            LoopConfig(**bad)


def test_growth_by_scaling_never_replaces_the_certificate_with_a_refuted_try(tmp_path):
    system = get_system("double_integrator")
    seen = []
    checks = _fake_checks(iter([(True, 50.0), (False, 53.0), (False, 52.0)]), seen)
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    result = run_loop(system, TrainConfig(**cfg), LoopConfig(rounds=3, fast_grid=10, starts=1, grow_rounds=0, grow_scales=(0.9, 0.95)),
                      tmp_path / "m.pt", verbose=False, checks=checks)
    assert result.certified and len(result.rounds) == 3
    saved = load_model(tmp_path / "m.pt")
    for got, want in zip(_weights(saved.barrier), seen[0]):
        assert torch.equal(got, want)
    assert saved.payload["loop"]["best"]["round"] == 0
    with pytest.raises(ValueError):
        LoopConfig(grow_scales=(1.0,))


def test_a_run_interrupted_during_the_scale_checks_resumes_and_keeps_the_certificate(tmp_path):
    """Round 0 certifies, the first scale check is interrupted; the resumed run re-checks and grows from the certified network."""
    system = get_system("double_integrator")
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    loop = dict(rounds=2, fast_grid=10, starts=1, grow_rounds=0, grow_scales=(0.98, 0.99))
    seen = []
    first = _fake_checks(iter([(True, 50.0)]), seen)
    calls = iter([first])

    def interrupted(barrier, loop_, seed):
        step = next(calls, None)
        if step is None:
            raise KeyboardInterrupt  # the user stops the run during the first scale check
        return step(barrier, loop_, seed)

    checks = interrupted
    with pytest.raises(KeyboardInterrupt):
        run_loop(system, TrainConfig(**cfg), LoopConfig(**loop), tmp_path / "m.pt", verbose=False, checks=checks)
    saved = load_model(tmp_path / "m.pt")
    assert [r["kind"] for r in saved.payload["loop"]["rounds"]] == ["round"] and saved.payload["loop"]["best"]["round"] == 0
    certified = seen[0]
    seen.clear()
    checks = _fake_checks(iter([(True, 50.0), (False, 53.0), (True, 52.0)]), seen)
    resumed = run_loop(system, TrainConfig(**cfg), LoopConfig(**loop), tmp_path / "m.pt", resume=True, verbose=False, checks=checks)
    assert [(r.round, r.kind) for r in resumed.rounds] == [(0, "round"), (1, "round"), (2, "scale 0.98"), (3, "scale 0.99")]
    for got, want in zip(seen[0], certified):  # round 1 checks the certified network, unchanged
        assert torch.equal(got, want)
    held = load_model(tmp_path / "m.pt")
    assert held.payload["loop"]["best"]["round"] == 3
    assert torch.allclose(_weights(held.barrier)[-2], 0.99 * certified[-2])


def test_growth_rounds_keep_the_largest_certified_set_and_stop_when_it_stops_growing(tmp_path):
    """Round 0 certifies; growth rounds expand each certified network and fine-tune refuted ones. Round 2 certifies
    a larger set (kept), rounds 3-6 do not beat it, so the patience of 4 rounds ends the growth after round 6;
    the scale check then starts from round 2's network."""
    system = get_system("double_integrator")
    seen = []
    outcomes = [(True, 50.0), (False, 55.0), (True, 53.0), (True, 52.0), (False, 56.0), (False, 57.0), (True, 51.0),
                (False, 60.0)]
    checks = _fake_checks(iter(outcomes), seen)
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    loop = LoopConfig(rounds=3, fast_grid=10, starts=1, finetune_iterations=3, expand_iterations=4, grow_rounds=12,
                      grow_patience=4, grow_time_factor=1e9, grow_scales=(0.9,), grow_passes=1)
    result = run_loop(system, TrainConfig(**cfg), loop, tmp_path / "m.pt", verbose=False, checks=checks)
    assert [(r.round, r.kind, r.certified) for r in result.rounds] == [
        (0, "round", True), (1, "round", False), (2, "round", True), (3, "round", True), (4, "round", False),
        (5, "round", False), (6, "round", True), (7, "scale 0.9", False)]
    # every certified round was expanded, every refuted one fine-tuned
    assert [r.expand_steps for r in result.rounds[:7]] == [4, 0, 4, 4, 0, 0, 0]  # round 6 was the last
    assert all(r.finetune_steps > 0 for r in result.rounds[:7] if not r.certified)
    for earlier, later in zip(seen[:6], seen[1:7]):  # each round checked a network the previous round changed
        assert any(not torch.equal(a, b) for a, b in zip(earlier, later))
    assert torch.allclose(seen[7][-2], 0.9 * seen[2][-2])  # the scaling starts from the best certified network
    saved = load_model(tmp_path / "m.pt")
    assert saved.payload["loop"]["best"]["round"] == 2
    for got, want in zip(_weights(saved.barrier), seen[2]):
        assert torch.equal(got, want)
    assert result.certified and "area of C 53.000" in result.summary_line()


def test_growth_rounds_are_bounded_and_can_be_turned_off(tmp_path):
    system = get_system("double_integrator")
    cfg = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))
    for grow, factor, want in ((2, 1e9, 3), (0, 1e9, 1), (5, 0.0, 1)):  # a time factor of 0 leaves no time to grow
        checks = _fake_checks(iter([(True, 50.0 + i) for i in range(6)]), [])
        loop = LoopConfig(rounds=3, fast_grid=10, starts=1, expand_iterations=2, grow_rounds=grow, grow_scales=(),
                          grow_time_factor=factor, grow_min_seconds=0.0)
        result = run_loop(system, TrainConfig(**cfg), loop, tmp_path / f"m{grow}{factor}.pt", verbose=False, checks=checks)
        assert len(result.rounds) == want and all(r.certified for r in result.rounds)
        assert load_model(tmp_path / f"m{grow}{factor}.pt").payload["loop"]["best"]["round"] == want - 1
    for bad in (dict(grow_rounds=-1), dict(grow_patience=1.5), dict(expand_iterations=-2), dict(grow_time_factor=-1.0),
                dict(grow_min_seconds=-1.0)):
        with pytest.raises(ValueError):
            LoopConfig(**bad)


def test_pcbf_certify_defaults_give_the_proof_at_least_the_loops_budget():
    """A barrier the loop certified (its round proof within LoopConfig's budget) is not left inconclusive by
    pcbf-certify's defaults: a 3-D proof of 65 973 boxes took 64-68 s against the old default of 60 s."""
    from certify.certification import CertifyOptions

    options, loop = CertifyOptions(), LoopConfig()
    assert options.proof_max_seconds >= loop.proof_max_seconds
    assert options.proof_max_boxes >= loop.proof_max_boxes
