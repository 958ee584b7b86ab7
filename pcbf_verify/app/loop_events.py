"""What a learn-verify loop that ends uncertified says about why: events for the training history.

Each event is (kind, remedy, message); ``pcbf_verify.app.loop`` records them in the history (saved in the model
file with the network the last round checked) and prints them on stderr.
"""

from __future__ import annotations


def shrinking_event(records: list, shrink_factor: float) -> tuple[str, str, str] | None:
    """C shrank round after round while counterexamples kept coming: more rounds will not help.

    The fine-tunes fix counterexamples by raising c or by moving C's boundary in; when the network
    cannot raise c there (measured on the Dubins car: 46-87 counterexamples every round, the area of C
    falling from 39.8 to 23.1 over six rounds), more rounds only shrink C further.
    """
    rounds = [r for r in records if r.kind == "round"]
    if len(rounds) < 2 or not rounds[0].area_C > 0 or rounds[-1].area_C >= shrink_factor * rounds[0].area_C:
        return None
    first, last = rounds[0], rounds[-1]
    counts = [r.counterexamples for r in rounds]
    return ("loop_shrink", "stopped",
            f"the loop ended uncertified with C shrinking from area {first.area_C:.3g} to {last.area_C:.3g} over "
            f"{len(rounds)} rounds while {min(counts)}-{max(counts)} counterexamples were found each round: the "
            "fine-tunes buy feasibility with volume where the network cannot raise c. More rounds will not help; "
            "try more --iterations or --samples (the training, not the fine-tunes, must find the barrier's shape), "
            "a larger --hidden, or a smaller --lambda-feas")


def tight_event(records: list, tight: list) -> tuple[str, str, str] | None:
    """Proofs that ran to their end with only boxes too thin to split: the condition is tight there.

    ``tight`` holds (round, undecided boxes) of each such proof, ``records`` the rounds this run of the loop checked
    (a resumed loop's earlier proofs are not in ``tight``, so neither are its earlier rounds).  The condition is tight at those states of C (c
    equal to the margin within rounding), and at margin 0 the claim needs c > 0 (docs/certificate.md, "The claim").
    A car that can stop, whose C meets S's boundary where the heading has no effect on h_theta, ended every round so
    (docs/training.md).
    """
    if not tight:
        return None
    rounds = sum(r.kind == "round" for r in records)
    last, boxes = tight[-1]
    return ("loop_tight", "none",
            f"{len(tight)} of the {rounds} rounds' proofs ran to their end with only boxes too thin to split "
            f"(round {last}: {boxes}): the condition is tight at those states of C, c equal to the margin within "
            "rounding, and at margin 0 the claim needs c > 0; C must leave those states (pcbf-certify's proof "
            "summary gives c there; docs/certificate.md, 'The claim')")


def loop_end_events(records: list, tight: list, shrink_factor: float, first: int = 0) -> list[tuple[str, str, str]]:
    """The events of an uncertified loop's end, in the order they are recorded; ``records[first:]`` are this run's."""
    return [e for e in (shrinking_event(records, shrink_factor), tight_event(records[first:], tight)) if e is not None]
