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


def _tight_rounds():
    """A round_checks stand-in: the grid finds nothing and every proof runs to its end with thin boxes left."""

    def fake(barrier, loop, seed):
        grid = CheckResult("grid", "passed", "", 0.0, {"area_C": 40.0, "min_margin": 1e-4, "points_in_C": 1000})
        proof = CheckResult("proof", "inconclusive", "6 boxes undecided", 0.0,
                            {"stopped_by": "done", "undecided_boxes": 6})
        return grid, grid, proof, None, []

    return fake


def test_a_loop_whose_proofs_end_on_thin_boxes_says_the_condition_is_tight(tmp_path):
    system = get_system("double_integrator")
    result = run_loop(system, TrainConfig(**CFG), LoopConfig(rounds=2, finetune_iterations=5), tmp_path / "m.pt",
                      verbose=False, checks=_tight_rounds())
    assert not result.certified
    events = load_model(tmp_path / "m.pt").history["collapses"]
    tight = [e for e in events if e["kind"] == "loop_tight"]
    assert len(tight) == 1 and "2 of the 2 rounds' proofs" in tight[0]["message"]
    assert "c > 0" in tight[0]["message"] and len(tight[0]["message"]) <= 400


def test_no_tight_event_when_the_proof_stops_at_its_budget(tmp_path):
    def budget(barrier, loop, seed):
        grid, _, proof, edge, found = _tight_rounds()(barrier, loop, seed)
        return grid, grid, CheckResult("proof", "inconclusive", "", 0.0, {"stopped_by": "max_boxes",
                                                                          "undecided_boxes": 900}), edge, found

    run_loop(get_system("double_integrator"), TrainConfig(**CFG), LoopConfig(rounds=2, finetune_iterations=5),
             tmp_path / "m.pt", verbose=False, checks=budget)
    assert all(e["kind"] != "loop_tight" for e in load_model(tmp_path / "m.pt").history["collapses"])
