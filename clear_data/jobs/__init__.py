"""Running a stage: one task per shard in parallel, progress in scenes, clean interrupts, failures recorded."""

from clear_data.errors import JobInterrupted
from clear_data.jobs.failures import SceneFailure, failures_table
from clear_data.jobs.runner import BACKENDS, parallel_map, plan_inputs, run_shards, stop_signals
from clear_data.jobs.stage import Stage
from clear_data.jobs.summary import JobSummary, ShardResult

__all__ = ["BACKENDS", "JobInterrupted", "JobSummary", "SceneFailure", "ShardResult", "Stage", "failures_table", "parallel_map", "plan_inputs",
           "run_shards", "stop_signals"]
