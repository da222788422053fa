"""What the log tools of ``recipes/`` share: reading a run's log (:mod:`.rows`; a reference run's log in our
metric names, :mod:`.reference`) and drawing its curves (:mod:`.curves`). Scripts import these; none of them
imports a script."""
from .curves import aggregate, draw, draw_reference, save_figure
from .reference import from_reference_rows, is_reference_row, with_success_last_episodes
from .rows import (RETURN_TASKS, evaluation_file, group_name, metrics_file, read_curve, read_rows, run_name,
                   task_metric, window_means)

__all__ = ["RETURN_TASKS", "aggregate", "draw", "draw_reference", "evaluation_file", "from_reference_rows",
           "group_name", "is_reference_row", "metrics_file", "read_curve", "read_rows", "run_name", "save_figure",
           "task_metric", "window_means", "with_success_last_episodes"]
