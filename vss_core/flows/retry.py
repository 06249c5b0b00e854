"""When a Prefect task of vss is retried: transient faults only, never bad input."""

from __future__ import annotations

from vss_core.errors import CorpusLockedError, VSSError

__all__ = ["retry_transient"]


def retry_transient(task_, task_run, state) -> bool:
    """``retry_condition_fn`` of vss tasks: retry on a corpus held by another write
    (:class:`~vss_core.errors.CorpusLockedError`) or an I/O error that is not a vss
    error about its input; never on anything else."""
    try:
        state.result()
    except CorpusLockedError:
        return True
    except VSSError:
        return False
    except OSError:
        return True
    except Exception:
        return False
    return False
