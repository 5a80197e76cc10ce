"""Helpers shared by the test tiers and the benchmarks (never imported by the packages)."""
