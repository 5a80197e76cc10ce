"""What a comparison runs: scenarios with fixed budgets, variants (method or ablation), seeds, and their jobs.

A grid is data (``experiments/*.json``) loaded into frozen dataclasses and validated on load. Expanding a grid gives
``Job`` values: one training run per (scenario, variant, seed), plus evaluation jobs (zero-shot transfer) and
representation jobs that depend on a training run. A job knows its task (``lab.tasks``: for a training run, the whole
`TrainConfig` as data), its directory, its log file and the file that marks it complete; it knows nothing about how it
is executed (``execution``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args

from lab.artefacts import COMPLETE_MARKER, TRAIN_ARTEFACTS
from lab.errors import CompareError
from lab.tasks import Task
from stsr_train.cli.train import config_from_args
from stsr_train.config import ABLATIONS as TRAINER_ABLATIONS
from stsr_train.config import METHODS as TRAINER_METHODS
from stsr_train.config import POSITIVE, TrainConfig, config_to_dict
from stsr_train.errors import ConfigError
from stsr_train.typed_data import build_dataclass, rule

__all__ = [
    "ABLATION_SWITCHES",
    "CLAIM_TESTS",
    "METHODS",
    "CampaignBlock",
    "CampaignSpec",
    "ClaimSpec",
    "CompareError",
    "EvalSpec",
    "GridSpec",
    "Job",
    "RepresentSpec",
    "RunSpec",
    "ScenarioSpec",
    "SectionSpec",
    "Variant",
    "check_folder_name",
    "expand_jobs",
    "grid_runs",
    "load_grid",
    "parse_variant",
    "train_config",
]

# The trainer's own lists, so a method or switch the trainer does not know cannot enter a grid.
METHODS: tuple[str, ...] = TRAINER_METHODS
ABLATION_SWITCHES: tuple[str, ...] = TRAINER_ABLATIONS


IMPORT_PATH = rule(lambda v: ":" in v, "must be 'package.module:factory'")
"""An external environment, named by the module and the factory that makes it."""

_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.]*$")
"""A name the lab turns into a folder (and into commit messages): letters, digits, '_' and '.', not starting with
'.' (so never '.' or '..'), no '/', no line break."""


def check_folder_name(value: object, what: str) -> str:
    """``value`` if it may name a folder under the grid's output (``_NAME``), else an error naming it and the rule."""
    if not isinstance(value, str) or not _NAME.match(value):
        raise CompareError(
            f"{what} {value!r} names a folder, so it must be letters, digits, '_' or '.', not start with '.' and "
            "hold no '/' or line break; rename it"
        )
    return value


@dataclass(frozen=True)
class Variant:
    """One line of a comparison: a trainer method, optionally with one STSR ablation switch turned on."""

    method: str
    ablation: str | None = None

    @property
    def name(self) -> str:
        """``stsr``, ``qmix``, ... or ``stsr-no-re`` for an ablation; used in paths and tables."""
        return self.method if self.ablation is None else f"{self.method}-{self.ablation}"


def parse_variant(text: str) -> Variant:
    """Read ``qmix`` or ``stsr-no-re`` (method, first dash, the trainer's ablation switch) into a ``Variant``."""
    method, _, ablation = text.partition("-")
    if method not in METHODS:
        raise CompareError(f"unknown method {method!r} in variant {text!r}; methods are {METHODS!r}")
    if not ablation:
        return Variant(method)
    if method != "stsr":
        raise CompareError(f"variant {text!r}: ablation switches apply to stsr only; write stsr-{ablation}")
    if ablation not in ABLATION_SWITCHES:
        raise CompareError(f"unknown ablation {ablation!r} in variant {text!r}; switches are {ABLATION_SWITCHES!r}")
    return Variant(method, ablation)


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario of the grid with its fixed training budget."""

    name: str
    """Key used in paths and tables: a built-in simulator scenario (``3s5z``) or an alias for an external env."""
    budget_steps: int = field(metadata=POSITIVE)
    """Environment steps each training run gets; fixed before any run and never changed after seeing results."""
    composition: Literal["heterogeneous", "homogeneous", "unstated"]
    """Whether the controlled team mixes agent types (the paper's distinction in Table 1); ad-hoc grids say unstated."""
    env: str | None = field(default=None, metadata=IMPORT_PATH)
    """``package.module:factory`` of an external PettingZoo ParallelEnv; ``None`` for a built-in scenario."""
    metric: Literal["win_rate", "return"] = "win_rate"
    """The headline number: test win rate, or test return for environments that have no win flag (mpe2)."""
    paper_budget_steps: int | None = field(default=None, metadata=POSITIVE)
    """The budget the paper trained with (SMAC: 2M steps for most maps), stated next to ours on the results page."""
    eval_interval_steps: int | None = field(default=None, metadata=POSITIVE)
    """Steps between greedy evaluations; ``None`` lets the trainer use its default."""
    eval_episodes: int | None = field(default=None, metadata=POSITIVE)
    """Greedy episodes per evaluation; ``None`` lets the trainer use its default."""
    why: str = ""
    """The reasoning behind the budget, quoted on the results page."""
    train_args: tuple[str, ...] = ()
    """Extra trainer flags for every run of this scenario (every method alike), e.g. an exploration schedule."""


@dataclass(frozen=True)
class SectionSpec:
    """One table of the results page: the variants that are compared on some scenarios."""

    name: str
    title: str
    scenarios: tuple[str, ...]
    variants: tuple[Variant, ...]
    budget_steps: int | None = field(default=None, metadata=POSITIVE)
    """This table's budget where it differs from the scenarios' (ablations at 1M on a 2M map). Runs that an earlier
    section already trains are not trained again: they are scored at this budget from their longer curves."""

    def budget(self, scenario: ScenarioSpec) -> int:
        return self.budget_steps if self.budget_steps is not None else scenario.budget_steps


@dataclass(frozen=True)
class EvalSpec:
    """Zero-shot transfer: each seed's run of ``source_variant`` on ``source_scenario`` evaluated on ``targets``."""

    source_scenario: str
    source_variant: Variant
    targets: tuple[str, ...]
    episodes: int = field(metadata=POSITIVE)


@dataclass(frozen=True)
class RepresentSpec:
    """Representation plot (paper Fig. 8) of trained runs."""

    scenario: str
    variant: Variant
    seeds: tuple[int, ...]


ClaimTest = Literal["beats", "worst", "faster", "transfer", "separation", "denser", "untested"]
CLAIM_TESTS: tuple[str, ...] = get_args(ClaimTest)
"""How a claim is decided (``lab.claims`` says what each test computes)."""


@dataclass(frozen=True)
class ClaimSpec:
    """One claim of the paper and the test that decides it from the grid's runs, declared before the runs."""

    id: str
    paper: str
    """What the paper says, quoted, with its section or figure."""
    test: ClaimTest
    section: str | None = None
    """The table whose runs and budget decide it (``beats``, ``worst``, ``faster``)."""
    scenario: str | None = None
    variant: Variant | None = None
    """The line the claim is about (``beats``, ``worst``, ``faster``)."""
    against: tuple[Variant, ...] = ()
    """The lines it is compared with."""
    threshold: float | None = None
    """``faster``: the test win rate to reach; ``separation``: the silhouette bound; ``transfer``: the win rate
    each target's 25th percentile must exceed."""
    why: str = ""
    """``untested``: why this grid cannot test it (a method we do not run, a map outside the grid)."""


@dataclass(frozen=True)
class CampaignBlock:
    """One block of a campaign's scope: sections (and post-training jobs) run to completion before the next block."""

    name: str
    title: str
    sections: tuple[str, ...]
    """Names of grid sections; ``transfer`` and ``represent`` stand for the grid's post-training jobs."""


@dataclass(frozen=True)
class CampaignSpec:
    """What makes a grid a campaign: its declared scope in priority order and the hyperparameters every run uses.

    A campaign keeps each finished job's compact artefacts next to its JSON file (``<folder>/runs/...``), where git
    can hold them; completion is read from there, so a fresh clone continues where the last machine stopped.
    """

    folder: Path
    """The folder of the campaign JSON; artefacts go under it."""
    blocks: tuple[CampaignBlock, ...]
    hyperparameters: dict[str, Any]
    """Declared trainer configuration (dotted keys, as ``config_to_dict`` flattens it) that every run must resolve
    to, apart from what a run is (scenario, method, ablations, seed, budget, evaluation schedule, run dir)."""
    declared: str = ""
    """When the declaration was fixed (before any run), e.g. ``2026-12-15``."""
    evaluation: str = ""
    """The evaluation protocol in words (quoted on the results page)."""
    verdict_rule: str = ""
    """How a method is said to beat another, fixed before the runs (quoted on the results page)."""


@dataclass(frozen=True)
class GridSpec:
    """A whole comparison: scenarios with budgets, the tables, the seeds and the post-training jobs."""

    name: str
    seeds: tuple[int, ...]
    scenarios: dict[str, ScenarioSpec]
    sections: tuple[SectionSpec, ...]
    transfer: EvalSpec | None = None
    represent: RepresentSpec | None = None
    notes: tuple[str, ...] = ()
    """Free text (reasoning, the paper-scale budget, what was cut) quoted on the results page."""
    source: Path | None = None
    """The JSON file the grid was read from, if any."""
    campaign: CampaignSpec | None = None
    """Set for a campaign: artefacts kept beside the JSON file, scope blocks, declared hyperparameters."""
    claims: tuple[ClaimSpec, ...] = ()
    """The paper's claims this grid tests, each with its deciding test (the results page judges them)."""

    def __post_init__(self) -> None:
        # Each of these becomes a path under the output folder (and the grid's name a campaign's commit messages).
        check_folder_name(self.name, "grid name")
        for key in self.scenarios:
            check_folder_name(key, f"grid {self.name!r}: scenario key")
        for target in self.transfer.targets if self.transfer is not None else ():
            check_folder_name(target, f"grid {self.name!r}: transfer target")
        if not self.seeds:
            raise CompareError(f"grid {self.name!r}: no seeds; give at least one (the results page wants 3 or more)")
        if len(set(self.seeds)) != len(self.seeds):
            raise CompareError(f"grid {self.name!r}: seeds {self.seeds!r} repeat; give distinct seeds")
        for section in self.sections:
            for scenario in section.scenarios:
                if scenario not in self.scenarios:
                    raise CompareError(
                        f"grid {self.name!r}, section {section.name!r}: scenario {scenario!r} has no budget; "
                        f"declare it under 'scenarios' (declared: {sorted(self.scenarios)!r})"
                    )
        if self.transfer is not None and self.transfer.source_scenario not in self.scenarios:
            raise CompareError(
                f"grid {self.name!r}: transfer source {self.transfer.source_scenario!r} is not a grid scenario"
            )
        if self.represent is not None and self.represent.scenario not in self.scenarios:
            raise CompareError(
                f"grid {self.name!r}: represent scenario {self.represent.scenario!r} is not a grid scenario"
            )
        if self.campaign is not None:
            named = [s.name for s in self.sections] + ["transfer", "represent"]
            listed = [name for block in self.campaign.blocks for name in block.sections]
            unknown = [name for name in listed if name not in named]
            if unknown:
                raise CompareError(
                    f"campaign {self.name!r}: blocks name {unknown!r}, which are neither sections {named[:-2]!r} "
                    "nor 'transfer'/'represent'"
                )
            order = [name for name in listed if name in named[:-2]]
            if order != named[:-2]:
                raise CompareError(
                    f"campaign {self.name!r}: blocks list sections in the order {order!r}, the grid declares "
                    f"{named[:-2]!r}; list every section once, in the grid's order (it is the order runs start in)"
                )
        for claim in self.claims:
            self._check_claim(claim)

    def _check_claim(self, claim: ClaimSpec) -> None:
        where = f"grid {self.name!r}, claim {claim.id!r}"
        if claim.test in ("beats", "worst", "faster"):
            sections = {s.name: s for s in self.sections}
            section = sections.get(claim.section or "")
            if section is None:
                raise CompareError(f"{where}: section {claim.section!r} is not one of {sorted(sections)!r}")
            if claim.scenario not in section.scenarios:
                raise CompareError(f"{where}: scenario {claim.scenario!r} is not in section {section.name!r}")
            lines = [v for v in (claim.variant, *claim.against) if v is not None]
            outside = [v.name for v in lines if v not in section.variants]
            if claim.variant is None or not claim.against or outside:
                raise CompareError(
                    f"{where}: needs 'variant' and 'against' from section {section.name!r}'s variants "
                    f"{[v.name for v in section.variants]!r}" + (f"; {outside!r} are not" if outside else "")
                )
            if claim.test == "faster" and (claim.threshold is None or not 0 < claim.threshold <= 1):
                raise CompareError(f"{where}: threshold={claim.threshold!r} must be a test win rate in (0, 1]")
        elif claim.test == "transfer" and (
            self.transfer is None or all(t == self.transfer.source_scenario for t in self.transfer.targets)
        ):
            raise CompareError(
                f"{where}: a 'transfer' claim needs the grid's 'transfer' jobs, to a map besides the source"
            )
        elif claim.test in ("separation", "denser") and self.represent is None:
            raise CompareError(f"{where}: a {claim.test!r} claim needs the grid's 'represent' jobs")
        elif claim.test == "untested" and not claim.why:
            raise CompareError(f"{where}: an 'untested' claim says why in 'why'")


@dataclass(frozen=True)
class RunSpec:
    """One training run of the grid."""

    scenario: ScenarioSpec
    variant: Variant
    seed: int

    @property
    def run_id(self) -> str:
        return f"{self.scenario.name}/{self.variant.name}/seed{self.seed}"


JobKind = Literal["train", "transfer", "represent"]


@dataclass(frozen=True)
class Job:
    """One task of the grid, with where it writes and what it waits for."""

    job_id: str
    kind: JobKind
    task: Task
    """What the job's worker process runs (``lab.tasks``)."""
    directory: Path
    """The job's own directory; the log and the completion marker live here."""
    outputs: tuple[Path, ...]
    """Files that must exist after a zero exit for the job to count as complete."""
    requires: tuple[str, ...] = ()
    """Job ids that must complete first (a transfer evaluation needs its training run)."""
    cost: float = 1.0
    """Relative cost for the ETA (environment steps for a training run)."""
    cost_group: str = ""
    """Jobs of one group have similar cost per unit (one scenario); the ETA learns a rate per group."""
    run: RunSpec | None = None
    meta: dict[str, str] = field(default_factory=dict)
    artefact_dir: Path | None = None
    """A campaign's folder for this job's compact artefacts (committed to git); ``None`` outside campaigns."""
    needs_here: tuple[Path, ...] = ()
    """Files that must exist on this machine before the job starts: a trained run's checkpoint, which git does not
    hold. Missing ones skip the job with a message (its training run finished on another machine)."""
    config: TrainConfig | None = None
    """A training run's whole configuration (the same data its task carries); ``None`` for other jobs."""
    keep: tuple[str, ...] = ()
    """Files of ``directory`` stored as the job's artefacts (a training run: ``TRAIN_ARTEFACTS``); empty: its
    ``outputs``."""
    resume_interrupted: bool = False
    """Whether an attempt cut off mid-way resumes from what it left in ``directory`` (an experiment script's run, on
    the machine it started on), or, as in a campaign, is trained again from scratch (another machine could not
    resume it either)."""

    @property
    def log_path(self) -> Path:
        return self.directory / "compare.log"

    @property
    def marker_path(self) -> Path:
        """The marker in the job's own (scratch) directory, written when its command succeeded."""
        return self.directory / COMPLETE_MARKER

    @property
    def result_dir(self) -> Path:
        """Where a complete job's results are read: the artefact folder of a campaign, else the job's directory."""
        return self.artefact_dir if self.artefact_dir is not None else self.directory

    @property
    def result_marker(self) -> Path:
        return self.result_dir / COMPLETE_MARKER

    def result_path(self, output: Path) -> Path:
        """One of ``outputs`` where the results are read (its copy among the artefacts, in a campaign)."""
        return self.result_dir / output.relative_to(self.directory)

    def kept_files(self) -> tuple[str, ...]:
        """The files stored as artefacts, relative to ``directory``."""
        return self.keep or tuple(str(p.relative_to(self.directory)) for p in self.outputs)

    def is_complete(self) -> bool:
        """A campaign job is complete when its artefacts are stored (whatever the scratch folder holds)."""
        return self.result_marker.is_file()


S = TypeVar("S")


def _build(cls: type[S], obj: Any, where: str, **derived: Any) -> S:
    """A spec from its JSON object by the trainer's builder (unknown, missing and mistyped fields and broken rules
    named; a variant read from its name), ``derived`` fields set by the lab; errors as CompareError after ``where``."""
    try:
        return build_dataclass(cls, obj, derived=derived, from_text={Variant: parse_variant})
    except ConfigError as error:
        raise CompareError(f"{where}: {error}") from None


def _titled(obj: Any) -> Any:
    """A section's or block's JSON object, its title defaulting to its name."""
    return {"title": obj["name"], **obj} if isinstance(obj, dict) and "name" in obj else obj


def _each(obj: dict[str, Any], key: str, where: str, build: Callable[[Any, str], Any]) -> dict[str, tuple[Any, ...]]:
    """``{key: specs}``, each built from an element of the list ``obj[key]`` under ``<where>[i]``; ``{}`` where
    ``obj[key]`` is no list (the builder of the whole names its type)."""
    items = obj.get(key)
    if not isinstance(items, list):
        return {}
    return {key: tuple(build(item, f"{where}[{i}]") for i, item in enumerate(items))}


def _scenario_from_json(name: str, obj: Any, where: str) -> ScenarioSpec:
    check_folder_name(name, f"{where}: scenario key")
    return _build(ScenarioSpec, obj, where, name=name)


def grid_from_json(obj: dict[str, Any], source: Path | None = None) -> GridSpec:
    """Build and validate a ``GridSpec`` from its JSON form (see ``experiments/paper_grid.json``)."""
    where = str(source) if source is not None else "grid"
    # The parts are built first, each under its own name in the errors; the grid's build then checks the rest.
    parts: dict[str, Any] = {}
    scenarios = obj.get("scenarios")
    if isinstance(scenarios, dict):
        parts["scenarios"] = {
            name: _scenario_from_json(name, spec, f"{where}: scenarios.{name}") for name, spec in scenarios.items()
        }
    parts |= _each(obj, "sections", f"{where}: sections", lambda s, at: _build(SectionSpec, _titled(s), at))
    for key, spec in (("transfer", EvalSpec), ("represent", RepresentSpec)):
        if isinstance(obj.get(key), dict):
            parts[key] = _build(spec, obj[key], f"{where}: {key}")
    if isinstance(obj.get("campaign"), dict):
        parts["campaign"] = _campaign_from_json(obj["campaign"], source, f"{where}: campaign")
    parts |= _each(obj, "claims", f"{where}: claims", lambda c, at: _build(ClaimSpec, c, at))
    return _build(GridSpec, {**obj, **parts}, where, source=source)


def _campaign_from_json(obj: dict[str, Any], source: Path | None, where: str) -> CampaignSpec:
    if source is None:
        raise CompareError(f"{where}: a campaign is read from its file (its artefacts live beside it); load_grid it")
    blocks = _each(obj, "blocks", f"{where}.blocks", lambda b, at: _build(CampaignBlock, _titled(b), at))
    return _build(CampaignSpec, {**obj, **blocks}, where, folder=source.resolve().parent)


def load_grid(path: Path) -> GridSpec:
    """Read a grid file; errors name the file and the field."""
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise CompareError(f"grid file {str(path)!r} does not exist; see experiments/ for the shipped grids") from None
    except json.JSONDecodeError as exc:
        raise CompareError(f"grid file {str(path)!r} is not valid JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise CompareError(f"grid file {str(path)!r} must hold a JSON object, not {type(obj).__name__}")
    return grid_from_json(obj, source=path)


def grid_runs(grid: GridSpec) -> list[RunSpec]:
    """Every training run of the grid, once each, in section order (the main table first), seed-major."""
    runs: dict[str, RunSpec] = {}
    for section in grid.sections:
        for seed in grid.seeds:
            for scenario in section.scenarios:
                spec = grid.scenarios[scenario]
                if section.budget_steps is not None:
                    spec = replace(spec, budget_steps=section.budget_steps)
                for variant in section.variants:
                    run = RunSpec(spec, variant, seed)
                    runs.setdefault(run.run_id, run)
    return list(runs.values())


def train_config(run: RunSpec, run_dir: Path, where: str = "grid") -> TrainConfig:
    """The trainer's configuration of one run: the grid's fields as data, then the scenario's ``train_args`` (trainer
    flags) on top, over the scenario's preset, read by the trainer's own parser (``config_from_args``)."""
    scenario = run.scenario
    values: dict[str, Any] = {
        "scenario": scenario.env if scenario.env is not None else scenario.name,
        "method": run.variant.method,
        "seed": run.seed,
        "budget_steps": scenario.budget_steps,
        "run_dir": str(run_dir),
        "progress": False,
    }
    if run.variant.ablation is not None:
        values["ablations"] = [run.variant.ablation]
    if scenario.eval_interval_steps is not None:
        values["eval_interval_steps"] = scenario.eval_interval_steps
    if scenario.eval_episodes is not None:
        values["eval_episodes"] = scenario.eval_episodes
    return config_from_args(scenario.train_args, values, prog=f"{where}: scenarios.{scenario.name}.train_args")


def run_path(runs: Path, scenario: str, variant: str, seed: int) -> Path:
    """Where a training run lives under a ``runs`` folder (a grid's scratch runs, a campaign's committed ones)."""
    return runs / scenario / variant / f"seed{seed}"


def run_directory(out: Path, run: RunSpec) -> Path:
    return run_path(out / "runs", run.scenario.name, run.variant.name, run.seed)


def _in_campaign(grid: GridSpec, out: Path, jobs: list[Job], train_jobs: dict[str, Job]) -> list[Job]:
    """A campaign's jobs keep their artefacts beside the campaign file, at the same relative path as under ``out``."""
    if grid.campaign is None:
        return jobs
    folder = grid.campaign.folder
    placed = []
    for job in jobs:
        needs: tuple[Path, ...] = ()
        if job.requires:
            needs = tuple(train_jobs[r].directory / "checkpoints" / "latest.json" for r in job.requires)
        placed.append(replace(job, artefact_dir=folder / job.directory.relative_to(out), needs_here=needs))
    return placed


def expand_jobs(grid: GridSpec, out: Path) -> list[Job]:
    """All jobs of the grid under ``out``: training runs, then transfer and representation jobs that need them.

    For a campaign each job also names its artefact folder (``<campaign folder>/runs/<scenario>/<variant>/seed<k>``
    for a training run), from which its completion is read.
    """
    jobs: list[Job] = []
    train_jobs: dict[str, Job] = {}
    where = str(grid.source) if grid.source is not None else f"grid {grid.name!r}"
    for run in grid_runs(grid):
        run_dir = run_directory(out, run)
        config = train_config(run, run_dir, where)
        job = Job(
            job_id=f"train:{run.run_id}",
            kind="train",
            task=Task("lab.trainer_tasks:train", {"config": config_to_dict(config)}),
            config=config,
            keep=TRAIN_ARTEFACTS,
            directory=run_dir,
            outputs=(run_dir / "eval.csv", run_dir / "final_eval.json"),
            cost=float(run.scenario.budget_steps),
            cost_group=run.scenario.name,
            run=run,
        )
        jobs.append(job)
        train_jobs[run.run_id] = job
    if grid.transfer is not None:
        t = grid.transfer
        source = grid.scenarios[t.source_scenario]
        for seed in grid.seeds:
            run = RunSpec(source, t.source_variant, seed)
            needed = train_jobs.get(run.run_id)
            if needed is None:
                raise CompareError(
                    f"grid {grid.name!r}: transfer needs run {run.run_id!r}, which no section trains; "
                    f"add {t.source_variant.name!r} on {t.source_scenario!r} to a section"
                )
            for target in t.targets:
                directory = out / "transfer" / run.scenario.name / run.variant.name / f"seed{seed}" / target
                result = directory / "eval.json"
                jobs.append(
                    Job(
                        job_id=f"transfer:{run.run_id}->{target}",
                        kind="transfer",
                        task=Task(
                            "lab.trainer_tasks:transfer",
                            {
                                "run_dir": str(needed.directory),
                                "scenario": target,
                                "episodes": t.episodes,
                                "seed": 10_000 + seed,
                                "out": str(result),
                            },
                        ),
                        directory=directory,
                        outputs=(result,),
                        requires=(needed.job_id,),
                        cost=0.0,
                        cost_group="transfer",
                        run=run,
                        meta={"target": target},
                    )
                )
    if grid.represent is not None:
        r = grid.represent
        for seed in r.seeds:
            run = RunSpec(grid.scenarios[r.scenario], r.variant, seed)
            needed = train_jobs.get(run.run_id)
            if needed is None:
                raise CompareError(
                    f"grid {grid.name!r}: represent needs run {run.run_id!r}, which no section trains; "
                    f"add {r.variant.name!r} on {r.scenario!r} to a section"
                )
            directory = out / "represent" / run.scenario.name / run.variant.name / f"seed{seed}"
            jobs.append(
                Job(
                    job_id=f"represent:{run.run_id}",
                    kind="represent",
                    task=Task("lab.trainer_tasks:represent", {"run_dir": str(needed.directory), "out": str(directory)}),
                    directory=directory,
                    outputs=(directory / "representation.png", directory / "representation.json"),
                    requires=(needed.job_id,),
                    cost=0.0,
                    cost_group="represent",
                    run=run,
                )
            )
    by_id = {job.job_id: job for job in jobs if job.kind == "train"}
    return _in_campaign(grid, out, jobs, by_id)
