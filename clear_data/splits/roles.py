"""Which logs each phase of CLEAR may read: a pure assignment of logs to roles.

NAVSIM scenes are windows that start at every frame of a log, so two scenes of one log share most
of their frames: a held-out figure is only held out when it is measured on logs no network saw.
The paper trains each phase on its own data — VAE and decoder, the LLM, scheduler and scorer — and
evaluates on navtest, other logs. The roles here are those phases, plus validation logs for model
selection and early stopping:

* ``generative`` — vocabulary k-means, PCA basis, VAE, decoder;
* ``cognitive`` — QA fine-tuning of the LLM;
* ``contrastive`` — decoder-made pools that train the scheduler and the scorer;
* ``validation`` — every network's held-out figures (settings are chosen here);
* ``test`` — only ``plan`` / ``evaluate`` / ``report``.

A log gets its role from an explicit list, from SQL over its scenes, or — for the rest — from a
seeded draw: the logs are ordered by sha256(seed, name) and cut into consecutive runs whose sizes
are the fractions' largest-remainder counts (at least one log per role). Roles share a log only
when the caller allows it; every figure measured under such a split says so.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

from clear_data.errors import ConfigError

ROLES = ("generative", "cognitive", "contrastive", "validation", "test")
FRACTION, LIST, SQL = "fraction", "list", "sql"  # how a log got its role


@dataclass(frozen=True)
class RoleRules:
    """How to assign roles: explicit logs per role, then fractions over the remaining logs."""

    fractions: dict[str, float] = field(default_factory=dict)  # role → share of the logs not named explicitly
    explicit: dict[str, tuple[str, ...]] = field(default_factory=dict)  # role → logs (from [logs] or resolved [sql])
    explicit_by: dict[str, str] = field(default_factory=dict)  # role → LIST | SQL
    seed: int = 0
    allow_shared: bool = False

    def __post_init__(self) -> None:
        for name in (*self.fractions, *self.explicit):
            if name not in ROLES:
                raise ConfigError(f"split: unknown role {name!r}; roles are {', '.join(ROLES)}")
        bad = {r: f for r, f in self.fractions.items() if not (isinstance(f, (int, float)) and math.isfinite(f) and f >= 0)}
        if bad:
            raise ConfigError(f"split: fractions must be finite and >= 0, got {bad}")


def draw_order(logs, seed: int) -> list[str]:
    """The logs in the seeded order the fractions cut (independent of ingest order and sharding)."""
    return sorted(logs, key=lambda log: (hashlib.sha256(f"clear-data/split/v1\x1f{seed}\x1f{log}".encode()).digest(), log))


def role_counts(n: int, fractions: dict[str, float]) -> dict[str, int]:
    """Largest-remainder counts of ``n`` logs over the roles with a positive fraction, at least one each.

    Ties go to the earlier role of ``ROLES``. Needs ``n`` >= the number of such roles (checked by the caller).
    """
    roles = [r for r in ROLES if fractions.get(r, 0) > 0]
    total = sum(fractions[r] for r in roles)
    quota = {r: n * fractions[r] / total for r in roles}
    counts = {r: max(1, math.floor(quota[r])) for r in roles}
    while sum(counts.values()) > n:  # the minimum of one took logs from the big roles: give back the most over quota
        r = max((r for r in roles if counts[r] > 1), key=lambda r: (counts[r] - quota[r], -roles.index(r)))
        counts[r] -= 1
    while sum(counts.values()) < n:
        r = max(roles, key=lambda r: (quota[r] - counts[r], -roles.index(r)))
        counts[r] += 1
    return counts


def assign_roles(logs, rules: RoleRules) -> dict[str, list[tuple[str, str]]]:
    """role → sorted [(log, assigned_by)] for every role of ``ROLES`` (possibly empty where its fraction is 0).

    Raises :class:`ConfigError` (one line) for an unknown log, a log in two roles without ``allow_shared``, too few
    logs for the roles the fractions must fill, and a role left without logs.
    """
    logs = sorted(set(logs))
    known = set(logs)
    out: dict[str, list[tuple[str, str]]] = {r: [] for r in ROLES}
    owner: dict[str, str] = {}
    for role in ROLES:
        for log in sorted(set(rules.explicit.get(role, ()))):
            if log not in known:
                raise ConfigError(f"split: role {role}: log {log!r} is not in the dataset")
            if log in owner and not rules.allow_shared:
                raise ConfigError(f"split: log {log!r} is given roles {owner[log]} and {role}; roles share logs only with "
                                  "allow_shared = true")
            owner.setdefault(log, role)
            out[role].append((log, rules.explicit_by.get(role, LIST)))
    drawn = [r for r in ROLES if r not in rules.explicit and rules.fractions.get(r, 0) > 0]
    rest = draw_order([log for log in logs if log not in owner], rules.seed)
    if drawn:
        if len(rest) < len(drawn):
            raise ConfigError(f"split: {len(rest)} log(s) left for the roles {', '.join(drawn)}, each needs at least one: "
                              f"the dataset needs at least {len(owner) + len(drawn)} logs for this split (it has "
                              f"{len(logs)}); or assign roles explicitly ([logs] / [sql] in --config)")
        start = 0
        for role, count in role_counts(len(rest), {r: rules.fractions[r] for r in drawn}).items():
            out[role] += [(log, FRACTION) for log in rest[start:start + count]]
            start += count
    empty = [r for r in ROLES if not out[r] and (r in rules.explicit or rules.fractions.get(r, 0) > 0)]
    if empty:
        raise ConfigError(f"split: role(s) {', '.join(empty)} got no logs")
    return {r: sorted(v) for r, v in out.items()}
