"""The SOS path of ``pcbf-train --method sos``: synthesize a polynomial barrier, and with --rounds let the certifier decide.

The SDP's answer holds only to solver tolerance, so with ``--rounds R`` each try goes through the loop's own
checks (``loop.round_checks``: grid, NLP, interval proof, edge rule) and the containment proof
(certify.containment: C inside {h >= 0}).  What a failed try changes:

* a counterexample or an unfinished proof of the condition: the previous alternation round's barrier is tried
  (every round keeps the previous one feasible with a larger eps: smaller sets, more margin);
* containment not proved: the safe box's inset doubles and the program is solved again;
* the system's required states not proved inside C (check ``required``): the try is not certified, as in the
  neural loop (pcbf-certify calls such a barrier vacuous); the synthesis already holds them where it can.

The model written is the certified try with the largest area of C, else the last one tried.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from certify.containment import prove_inside_safe_set
from certify.required import prove_required
from learner.sos import SOSConfig, SOSResult, synthesize
from pcbf_verify.app.loop import LoopConfig, round_checks
from pcbf_verify.checkpoint import save_model
from pcbf_verify.systems.base import ControlAffineSystem


@dataclass
class SOSTry:
    """One barrier the loop checked."""

    round: int
    iterate: int  # the alternation round of the synthesis it came from (0: the LQR start)
    inset: float
    seconds: float
    area_C: float | None
    coverage: float | None
    leak: float | None
    min_margin: float | None
    counterexamples: int
    proof: str
    edge: str
    containment: str
    certified: bool
    required: str = "not run"  # the required states inside C: passed / failed / inconclusive (none: not run)


@dataclass
class SOSLoopResult:
    system: ControlAffineSystem
    certified: bool
    tries: list = field(default_factory=list)
    seconds: float = 0.0
    output: Path | None = None
    synthesis: SOSResult | None = None

    def summary_line(self) -> str:
        ok = [t for t in self.tries if t.certified]
        best = max(ok, key=lambda t: t.area_C or 0.0) if ok else (self.tries[-1] if self.tries else None)
        area = f", area of C {best.area_C:.3f}" if best is not None and best.area_C is not None else ""
        cov = f", coverage {100 * best.coverage:.1f}% of the kernel" if best is not None and best.coverage is not None else ""
        state = "certified (sound)" if self.certified else "not certified"
        n = len(self.tries)
        return (f"pcbf-train: {self.system.name} sos: {state} after {n} tr{'ies' if n != 1 else 'y'} in "
                f"{self.seconds:.1f} s{area}{cov} -> {self.output}")


def check_try(barrier, loop: LoopConfig, seed: int, kernel) -> dict:
    """The loop's checks of one polynomial barrier, and containment after a passed proof and edge rule."""
    grid, nlp, proof, edge, found = round_checks(barrier, loop, seed, kernel)
    inside = None
    if not found and proof is not None and proof.status == "passed" and edge is not None and edge.status == "passed":
        inside = prove_inside_safe_set(barrier, max_seconds=loop.proof_max_seconds, max_boxes=loop.proof_max_boxes)
    required = None
    if inside is not None and inside.status == "passed" and barrier.system.required:
        required = prove_required(barrier)
    f = grid.figures
    return {"area_C": f.get("area_C"), "coverage": f.get("coverage"), "leak": f.get("leak"),
            "min_margin": f.get("min_margin"), "counterexamples": len(found),
            "proof": proof.status if proof is not None else "not run", "edge": edge.status if edge is not None else "not run",
            "containment": inside.status if inside is not None else "not run",
            "required": required.status if required is not None else "not run",
            "certified": inside is not None and inside.status == "passed"
            and (not barrier.system.required or (required is not None and required.status == "passed"))}


def training_record(system: ControlAffineSystem, config: SOSConfig, synthesis: SOSResult, seconds: float,
                    tries: list) -> dict:
    return {"method": "sos", **config.to_dict(), "system": system.reference, "seconds": seconds,
            "sos": synthesis.figures, "tries": [asdict(t) for t in tries]}


def run_sos(system: ControlAffineSystem, config: SOSConfig, output: Path, rounds: int = 0, seed: int = 0,
            kernel=None, seconds: float | None = None, verbose: bool = True,
            loop: LoopConfig | None = None) -> SOSLoopResult:
    """Synthesize (and with rounds > 0 check and adapt), write the model file, return what happened.

    (Its parameters are pcbf-train's for the SOS path, as train_cmd passes them: the system, the synthesis settings,
    the output, and the loop's rounds, seed, kernel, time budget and verbosity, each with run_loop's default;
    ``loop`` holds the checks' settings, e.g. the proof's budget.)
    """
    start = time.perf_counter()
    say = print if verbose else None
    synthesis = synthesize(system, config, say=say)
    result = SOSLoopResult(system, False, output=output, synthesis=synthesis)
    chosen = synthesis.barrier
    loop = loop or LoopConfig()
    k = synthesis.figures["best_round"]
    best = None
    for r in range(rounds):
        if seconds is not None and time.perf_counter() - start > seconds:
            break
        barrier = synthesis.barrier_at(k)
        t0 = time.perf_counter()
        figures = check_try(barrier, loop, seed, kernel)
        attempt = SOSTry(round=r + 1, iterate=k, inset=config.inset, seconds=time.perf_counter() - t0, **figures)
        result.tries.append(attempt)
        if say is not None:
            say(f"sos check {r + 1}: round {k} of the synthesis, inset {config.inset:g}: proof {attempt.proof}, "
                f"edge {attempt.edge}, containment {attempt.containment}"
                + (f", required states {attempt.required}" if system.required else "")
                + f", {attempt.counterexamples} counterexample(s)"
                + (f", coverage {100 * attempt.coverage:.1f}%" if attempt.coverage is not None else ""))
        chosen = barrier
        if attempt.certified:
            best = barrier
            result.certified = True
            break
        if attempt.containment == "failed" or attempt.containment == "inconclusive":
            config = replace(config, inset=min(2 * config.inset if config.inset > 0 else 0.01, 0.4))
            synthesis = synthesize(system, config, say=say)
            k = synthesis.figures["best_round"]
        elif k > 0:
            k = max(0, k - max(1, len(synthesis.iterates) // 4))
        else:
            break
    final = best if best is not None else chosen
    result.seconds = time.perf_counter() - start
    history = {key: list(v) for key, v in synthesis.history.items()}
    save_model(output, final, training_record(system, config, synthesis, result.seconds, result.tries), history)
    result.synthesis = synthesis
    return result
