"""Entry points of vss's Prefect deployments (``deploy/prefect.yaml``); the flows are
:mod:`vss_core.flows`."""
