"""A check shared by the tests of the files that record their code (``code_version``)."""

import re

from torchrl_jepa.experiment.provenance import code_version


def same_checkout(record: dict) -> bool:
    """Whether ``record`` is a ``code_version()`` of this checkout's package, at any commit (a
    test may run while the checkout commits): same keys, version, and a commit exactly when
    this process has one."""
    here = code_version()
    commit = record.get("commit")
    return (
        set(record) == set(here)
        and record["package"] == here["package"]
        and (commit is None) == (here["commit"] is None)
        and (commit is None or re.fullmatch(r"[0-9a-f]{40}", commit) is not None)
        and isinstance(record["dirty"], bool) == isinstance(here["dirty"], bool)
    )
