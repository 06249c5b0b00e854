"""Entry point of the ``synthesize`` deployment (``deploy/prefect.yaml``): the flow is
:func:`vss_core.flows.synthesize.synthesize`."""

from vss_core.flows.synthesize import synthesize

__all__ = ["synthesize"]
