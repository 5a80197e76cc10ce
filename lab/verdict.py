"""The verdict rule, once: when one line beats another on a metric, from their summaries over seeds.

``beats(a, b)``: ``a``'s interquartile range lies entirely above ``b``'s (``a.q25 > b.q75``; then ``a``'s median is
higher too), both with at least one finished seed. It is the rule paper_2m's campaign.json declares (``verdict_rule``)
and the one paper_grid's page states. The claims (``lab.claims``) apply it to each line a claim names; the results
page's table verdict (`verdict`) applies it to the best other line by median.
"""

from __future__ import annotations

from lab.aggregate import Summary

__all__ = ["beats", "verdict"]


def beats(a: Summary, b: Summary) -> bool:
    """The verdict rule: ``a``'s IQR lies entirely above ``b``'s (so its median is higher too)."""
    return a.n > 0 and b.n > 0 and a.q25 > b.q75


def verdict(stsr: Summary, others: dict[str, Summary]) -> str:
    """STSR against the best other line by median: ``wins`` / ``loses`` when one beats the other by the rule;
    otherwise ``ties`` (within seed noise), with the sign of the median difference."""
    ranked = [(name, s) for name, s in others.items() if s.n > 0]
    if stsr.n == 0 or not ranked:
        return "no data"
    name, best = max(ranked, key=lambda item: item[1].median)
    if beats(stsr, best):
        return f"wins (IQR above the best baseline, {name})"
    if beats(best, stsr):
        return f"loses (IQR below the best baseline, {name})"
    sign = "ahead of" if stsr.median > best.median else ("level with" if stsr.median == best.median else "behind")
    return f"ties (IQRs overlap; median {sign} {name})"
