"""No silent collapse in the loop: rounds that end uncertified with C shrinking say so in the model file."""

from certify.results import CheckResult, Counterexample
from learner.train import TrainConfig
from pcbf_verify import get_system, load_model
from pcbf_verify.app.loop import LoopConfig, run_loop

CFG = dict(iterations=40, init_iterations=10, final_iterations=10, samples=128, pool_size=2000, hidden=(8,))


def _refuted_rounds(areas):
    """A round_checks stand-in: every round refuted, with the given areas of C."""
    areas = iter(areas)

    def fake(barrier, loop, seed):
        grid = CheckResult("grid", "failed", "", 0.0, {"area_C": next(areas), "min_margin": -0.5, "points_in_C": 1000})
        return grid, grid, None, None, [Counterexample([4.0, 3.0], 0.1, -0.5, "grid", True)]

    return fake


def test_a_loop_that_keeps_shrinking_c_says_so(tmp_path):
    system = get_system("double_integrator")
    result = run_loop(system, TrainConfig(**CFG), LoopConfig(rounds=3, finetune_iterations=5), tmp_path / "m.pt",
                      verbose=False, checks=_refuted_rounds([40.0, 30.0, 20.0]))
    assert not result.certified
    events = load_model(tmp_path / "m.pt").history["collapses"]
    assert [e["kind"] for e in events][-1] == "loop_shrink"
    assert "from area 40 to 20 over 3 rounds" in events[-1]["message"] and "--iterations" in events[-1]["message"]


def test_no_loop_event_when_c_holds_its_size(tmp_path):
    system = get_system("double_integrator")
    run_loop(system, TrainConfig(**CFG), LoopConfig(rounds=3, finetune_iterations=5), tmp_path / "m.pt",
             verbose=False, checks=_refuted_rounds([40.0, 38.0, 36.0]))
    events = load_model(tmp_path / "m.pt").history["collapses"]
    assert all(e["kind"] != "loop_shrink" for e in events)
