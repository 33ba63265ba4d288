"""The pipelines below the CLI: training a run folder stage by stage
(:mod:`.train`), evaluating a run on the synthetic benchmark (:mod:`.evaluate`, with
its bound rows in :mod:`.eval_bounds` and result-file export in :mod:`.eval_export`),
the run folder's config check (:mod:`.run_folder`) and its training record
(:mod:`.train_summary`).

``pipspose.commands`` are argument shells over these; ``pipspose.experiments`` and
``pipspose.viz`` import them, never the commands.
"""
