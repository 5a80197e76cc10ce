"""The lab: the tooling that runs this project's experiments, outside the product (not in the wheel).

Comparison grids and campaigns (`grid`, `grid_select`, `campaign`), the runner that executes their jobs on frozen
code (`execution`, `code_snapshot`, `worker`), the artefacts committed to git (`artefacts`), aggregation, plots, the
paper's claims judged and the results page (`aggregate`, `plots`, `claims`, `results_page`), and the experiment
scripts' helpers (`committed_runs`). The command is `compare` (`lab/compare.py`): ``python -m lab compare ...``, or
``python -m stsr_train compare ...`` from a checkout, which runs the same program.

The lab imports the product (`stsr_train`, `sim_node`, `stsr_ros`); the product never imports the lab
(tests/helpers/layers.py).
"""
