"""The grasp benchmark: episodes from a built bank, scored with the paper's metrics (SR, DTM).

- :mod:`pipeline.eval.tasks`: the task table (``tasks.csv``): category, part, the grasp type a person shows.
- :mod:`pipeline.eval.scenes`: a table before the simulated SR3, a static RGB-D camera, seeded layouts in
  which the target stands like any distractor.
- :mod:`pipeline.eval.user`: the simulated person and their two gestures (imports nothing of the runtime).
- :mod:`pipeline.eval.sensing`: the gestures rendered into camera frames, detected and lifted with depth.
- :mod:`pipeline.eval.episode`: one episode prepared once for every method; execution and scoring.
- :mod:`pipeline.eval.methods`: the evaluated methods (ablations, baselines, oracle) and their decisions.
- :mod:`pipeline.eval.runner`: the suite, dev/test seed splits, the resumable parallel runner.
- :mod:`pipeline.eval.report`: SR/DTM tables, paired differences, the stage funnel.
- :mod:`pipeline.eval.record`: the per-(episode, method) record and its JSONL store.

``membank episode`` and ``membank eval`` (:mod:`pipeline.cli.eval`) are the verbs.
"""
