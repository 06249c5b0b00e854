"""vss's Prefect flows (thin orchestration over :mod:`vss_core`): ``build-corpus``
(:mod:`.build_corpus`) and ``synthesize`` (:mod:`.synthesize`).  They live in the
package, so an installed wheel has them; the repository's ``flows/`` folder holds the
deployment entry points (``deploy/prefect.yaml``) that import them from here."""
