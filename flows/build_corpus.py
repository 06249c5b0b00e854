"""Entry point of the ``build-corpus`` deployment (``deploy/prefect.yaml``): the flow is
:func:`vss_core.flows.build_corpus.build_corpus`."""

from vss_core.flows.build_corpus import build_corpus

__all__ = ["build_corpus"]
