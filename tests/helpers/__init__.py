"""Helpers shared by the test packages; import them as `from tests.helpers.<module> import ...`.

- paths: the repository root and the test-artifacts folder.
- cli: the `gaudp-workbench` Typer app invoked in-process.
- processes: child environments and subprocess runners (run to completion, SIGKILL at a trigger).
- tally: the per-section counts written to test-artifacts/reliability.json.
- store: small real episode stores and episodes built from a StoreSpec.
- records: EpisodeRecords (an analytic table-plane scene, a tiny one, real simulator steps).
- policy: policy batches of the right shapes and a tiny real reconstructor.
"""
