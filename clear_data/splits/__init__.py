"""Roles of logs in CLEAR's data phases (generative, cognitive, contrastive, validation, test): the one home of the
train / held-out split of every job."""

from clear_data.splits.roles import ROLES, RoleRules, assign_roles
from clear_data.splits.table import SPLIT, Splits, read_splits, role_tokens, scene_logs

__all__ = ["ROLES", "SPLIT", "RoleRules", "Splits", "assign_roles", "read_splits", "role_tokens", "scene_logs"]
