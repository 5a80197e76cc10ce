"""Experiments: comparison grids, their execution and aggregation, plots, the results page, paper Fig. 8."""
