"""The paper's claims, judged from a grid's finished runs by tests declared in the grid file before the runs.

Each claim (``ClaimSpec``) quotes the paper and names its test:

- ``beats``: ``variant`` beats every line of ``against`` on the scenario's headline metric at the section's budget,
  by the verdict rule (``lab.verdict.beats``: interquartile range entirely above, so median higher too).
  *Reproduced* when it beats all of them, *not reproduced* when any of them beats it, *undecided* otherwise.
- ``worst``: every line of ``against`` beats ``variant`` (reproduced); not reproduced when it beats any of them.
- ``faster``: ``variant`` reaches the test win rate ``threshold`` in fewer env steps than every line of ``against``:
  its IQR of steps-to-threshold entirely below theirs. A run that never got there counts as the budget (a lower
  bound), so two lines that both missed it are undecided. Not reproduced when any of them is faster.
- ``transfer``: the source policies still win on every target map other than the source: each target's 25th
  percentile of win rate above ``threshold`` (default 0). Not reproduced when some target's median is at or below it.
- ``separation``: both embeddings of the representation job separate the types: every seed's silhouette (in the
  full latent space) above ``threshold`` in both branches. Not reproduced when either branch's median is at or
  below it.
- ``denser``: the predictor (self-supervised) branch is denser by type than the RL branch: its spread below the RL
  branch's on every seed; not reproduced when above on every seed.
- ``untested``: outside what the grid runs; the claim says why.

A claim whose runs have not all finished is *not tested yet*, with how many are in.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from lab.aggregate import GridResults, Reach, Summary, reach_summary, summarise
from lab.grid import ClaimSpec, CompareError, RunSpec, Variant
from lab.verdict import beats

__all__ = ["ClaimVerdict", "judge_claim", "judge_claims"]

Status = Literal["reproduced", "not reproduced", "undecided", "not tested yet", "not tested"]


@dataclass(frozen=True)
class ClaimVerdict:
    status: Status
    evidence: str
    """The numbers the status was decided on, or what is missing."""


def _ordering(claimed: list[bool], opposite: list[bool]) -> Status:
    if all(claimed):
        return "reproduced"
    return "not reproduced" if any(opposite) else "undecided"


def _percent(s: Summary) -> str:
    return s.fmt(percent=True) + (" %" if s.n else "")


def _steps(value: float) -> str:
    if value >= 1e6:
        return f"{value / 1e6:.2f}M"
    return f"{value / 1e3:.0f}k" if value >= 1e3 else f"{value:.0f}"


def _reach_text(r: Reach) -> str:
    if r.runs == 0:
        return "not run"
    s = r.steps
    return f"{_steps(s.median)} [{_steps(s.q25)}, {_steps(s.q75)}] ({r.reached}/{r.runs} reached)"


def _line_claim(claim: ClaimSpec) -> tuple[str, Variant]:
    """The scenario and line of a claim about lines of a table (the grid checked both exist when it was loaded)."""
    if claim.scenario is None or claim.variant is None:
        raise CompareError(f"claim {claim.id!r}: test {claim.test!r} needs 'scenario' and 'variant'")
    return claim.scenario, claim.variant


def _unfinished(results: GridResults, scenario: str, lines: list[Variant]) -> str | None:
    """How many of the runs are in, unless every seed of every line has finished."""
    spec = results.grid.scenarios[scenario]
    wanted = len(lines) * len(results.grid.seeds)
    done = sum(RunSpec(spec, v, seed).run_id in results.curves for v in lines for seed in results.grid.seeds)
    return None if done == wanted else f"{done} of {wanted} runs finished"


def _not_yet(unfinished: str, evidence: str, any_run: bool) -> ClaimVerdict:
    """Not tested yet; the numbers so far are shown, for reading the page while the grid runs, not for deciding."""
    return ClaimVerdict("not tested yet", f"{unfinished}; so far: {evidence}" if any_run else unfinished)


def _section_budget(results: GridResults, claim: ClaimSpec, scenario: str) -> int:
    section = next(s for s in results.grid.sections if s.name == claim.section)
    return section.budget(results.grid.scenarios[scenario])


def _judge_ordering(results: GridResults, claim: ClaimSpec) -> ClaimVerdict:
    scenario, variant = _line_claim(claim)
    budget = _section_budget(results, claim, scenario)
    metric = results.grid.scenarios[scenario].metric
    fmt: Callable[[Summary], str] = _percent if metric == "win_rate" else (lambda s: s.fmt(percent=False))
    own = results.summary(scenario, variant, metric, budget)
    others = {v.name: results.summary(scenario, v, metric, budget) for v in claim.against}
    label = "test win rate" if metric == "win_rate" else "test return"
    evidence = f"{label} at {_steps(budget)}: {variant.name} {fmt(own)}; " + "; ".join(
        f"{name} {fmt(s)}" for name, s in others.items()
    )
    unfinished = _unfinished(results, scenario, [variant, *claim.against])
    if unfinished is not None:
        return _not_yet(unfinished, evidence, any(s.n for s in (own, *others.values())))
    if claim.test == "beats":
        status = _ordering([beats(own, s) for s in others.values()], [beats(s, own) for s in others.values()])
    else:
        status = _ordering([beats(s, own) for s in others.values()], [beats(own, s) for s in others.values()])
    return ClaimVerdict(status, evidence)


def _judge_faster(results: GridResults, claim: ClaimSpec) -> ClaimVerdict:
    scenario, variant = _line_claim(claim)
    threshold = claim.threshold if claim.threshold is not None else 0.8
    budget = _section_budget(results, claim, scenario)
    reach = {
        v.name: reach_summary(results.seed_curves(scenario, v), "win_rate", threshold, budget)
        for v in (variant, *claim.against)
    }
    own = reach.pop(variant.name)
    # fewer steps is better: compare negated step counts with the same rule
    faster = [beats(_negated(own.steps), _negated(r.steps)) for r in reach.values()]
    slower = [beats(_negated(r.steps), _negated(own.steps)) for r in reach.values()]
    evidence = (
        f"env steps to {100 * threshold:.0f} % test win rate (never reached = the {_steps(budget)} budget): "
        f"{variant.name} {_reach_text(own)}; " + "; ".join(f"{n} {_reach_text(r)}" for n, r in reach.items())
    )
    unfinished = _unfinished(results, scenario, [variant, *claim.against])
    if unfinished is not None:
        return _not_yet(unfinished, evidence, any(r.runs for r in (own, *reach.values())))
    return ClaimVerdict(_ordering(faster, slower), evidence)


def _negated(s: Summary) -> Summary:
    return Summary(-s.median, -s.q75, -s.q25, s.n)


def _judge_transfer(results: GridResults, claim: ClaimSpec) -> ClaimVerdict:
    transfer = results.grid.transfer
    if transfer is None:
        raise CompareError(f"claim {claim.id!r}: a 'transfer' claim needs the grid's 'transfer' jobs")
    floor = claim.threshold if claim.threshold is not None else 0.0
    by_target = {
        t: summarise([r.win_rate for r in results.transfer if r.target == t])
        for t in transfer.targets
        if t != transfer.source_scenario
    }
    source = summarise([r.win_rate for r in results.transfer if r.target == transfer.source_scenario])
    evidence = f"zero-shot test win rate of the {transfer.source_scenario} policies: " + "; ".join(
        f"{t} {_percent(s)}" for t, s in by_target.items()
    )
    if source.n:
        evidence += f" (the source map under the same protocol: {_percent(source)})"
    wanted = len(results.grid.seeds) * len(by_target)
    done = sum(s.n for s in by_target.values())
    if done < wanted:
        return _not_yet(f"{done} of {wanted} transfer evaluations finished", evidence, done > 0)
    status = _ordering([s.q25 > floor for s in by_target.values()], [s.median <= floor for s in by_target.values()])
    return ClaimVerdict(status, evidence)


def _represent_values(results: GridResults, key: str) -> list[float]:
    represent = results.grid.represent
    if represent is None:
        raise CompareError(f"grid {results.grid.name!r}: claims on the representation need its 'represent' jobs")
    spec = results.grid.scenarios[represent.scenario]
    values = []
    for seed in represent.seeds:
        info = results.represent.get(RunSpec(spec, represent.variant, seed).run_id, {})
        value = info.get(key)
        values.append(float(value) if isinstance(value, int | float) else math.nan)
    return values


def _judge_represent(results: GridResults, claim: ClaimSpec) -> ClaimVerdict:
    kind = "silhouette" if claim.test == "separation" else "spread"
    rl, predictor = (_represent_values(results, f"{kind}_{branch}") for branch in ("rl", "predictor"))
    seeds = [(a, b) for a, b in zip(rl, predictor, strict=True) if math.isfinite(a) and math.isfinite(b)]
    listed = ", ".join(f"{a:.3f} / {b:.3f}" for a, b in seeds)
    if claim.test == "separation":
        bound = claim.threshold if claim.threshold is not None else 0.25
        evidence = f"silhouette by type (RL / predictor branch) per seed: {listed}; bound {bound:g}"
        claimed = [a > bound and b > bound for a, b in seeds]
        opposite = [summarise(rl).median <= bound or summarise(predictor).median <= bound]
    else:
        evidence = f"spread by type (RL / predictor branch, lower = denser) per seed: {listed}"
        claimed = [b < a for a, b in seeds]
        opposite = [all(b > a for a, b in seeds)]
    if len(seeds) < len(rl):
        return _not_yet(f"{len(seeds)} of {len(rl)} representation jobs finished", evidence, bool(seeds))
    status = _ordering(claimed, opposite)
    return ClaimVerdict(status, evidence)


def judge_claim(results: GridResults, claim: ClaimSpec) -> ClaimVerdict:
    if claim.test in ("beats", "worst"):
        return _judge_ordering(results, claim)
    if claim.test == "faster":
        return _judge_faster(results, claim)
    if claim.test == "transfer":
        return _judge_transfer(results, claim)
    if claim.test in ("separation", "denser"):
        return _judge_represent(results, claim)
    return ClaimVerdict("not tested", claim.why)


def judge_claims(results: GridResults) -> list[tuple[ClaimSpec, ClaimVerdict]]:
    return [(claim, judge_claim(results, claim)) for claim in results.grid.claims]
