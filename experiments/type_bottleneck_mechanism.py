"""Block a of the type_bottleneck campaign, read by its own rule from the committed artefacts (no training).

    python experiments/type_bottleneck_mechanism.py

Per run: the medians of type_error_ratio and of type_probe_accuracy - type_probe_chance over the metrics rows after
pretraining (env_step above the first logged row, which pretraining's random episodes fill), the median and IQR of r_d
while its coefficient is above zero, and the represent job's silhouettes; then the verdict of each target.
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from pathlib import Path

CAMPAIGN = Path(__file__).resolve().parent / "campaigns" / "type_bottleneck"
VARIANTS = ("stsr", "stsr-leaky-decoder")
RATIO_TARGET, PROBE_MARGIN, SILHOUETTE_TARGET = 1.5, 0.05, 0.25


def _column(rows: list[dict[str, str]], name: str) -> list[float]:
    return [float(r[name]) for r in rows if r.get(name) not in (None, "") and math.isfinite(float(r[name]))]


def _quartiles(values: list[float]) -> str:
    if len(values) < 2:
        return "n/a"
    q1, q2, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return f"{q2:.4f} [{q1:.4f}, {q3:.4f}]"


def read_run(run: Path, represent: Path) -> dict[str, object]:
    rows = list(csv.DictReader((run / "metrics_summary.csv").open()))
    after = rows[1:]  # the first logged row falls in pretraining
    ratio = statistics.median(_column(after, "type_error_ratio"))
    probe = statistics.median(_column(after, "type_probe_accuracy"))
    chance = statistics.median(_column(after, "type_probe_chance"))
    live = [r for r in after if r.get("coef_d") not in (None, "") and float(r["coef_d"]) > 0]
    found = represent / "representation.json"
    report = json.loads(found.read_text()) if found.is_file() else {}
    final = list(csv.DictReader((run / "eval.csv").open()))[-1]
    return {
        "ratio": ratio,
        "probe_minus_chance": probe - chance,
        "r_d": _quartiles(_column(live, "r_d")),
        "silhouette_decoded": report.get("silhouette_decoded", math.nan),
        "silhouette_predictor": report.get("silhouette_predictor", math.nan),
        "final_win_rate": float(final["test_win_rate"]),
    }


def main() -> None:
    for scenario in sorted(p.name for p in (CAMPAIGN / "runs").iterdir()):
        for variant in VARIANTS:
            for run in sorted((CAMPAIGN / "runs" / scenario / variant).glob("seed*")):
                if not (run / "COMPLETE.json").is_file():
                    continue
                represent = CAMPAIGN / "represent" / scenario / variant / run.name
                got = read_run(run, represent)
                verdicts = []
                if variant == "stsr":
                    high = float(str(got["ratio"])) >= RATIO_TARGET
                    verdicts.append(f"ratio>={RATIO_TARGET}: {'met' if high else 'missed'}")
                    near = abs(float(str(got["probe_minus_chance"]))) <= PROBE_MARGIN
                    verdicts.append(f"probe within {PROBE_MARGIN} of chance: {'met' if near else 'missed'}")
                    sil = float(str(got["silhouette_decoded"]))
                    if math.isfinite(sil):
                        met = "met" if sil >= SILHOUETTE_TARGET else "missed"
                        verdicts.append(f"silhouette>={SILHOUETTE_TARGET}: {met}")
                print(
                    f"{scenario:14s} {variant:20s} {run.name}: type_error_ratio {got['ratio']:.3f}, probe - chance "
                    f"{got['probe_minus_chance']:+.3f}, r_d median [IQR] while on {got['r_d']}, silhouette decoded "
                    f"{got['silhouette_decoded']:.3f} / predictor {got['silhouette_predictor']:.3f}, final test win "
                    f"{got['final_win_rate']:.2f}" + (f"  ({'; '.join(verdicts)})" if verdicts else "")
                )


if __name__ == "__main__":
    main()
