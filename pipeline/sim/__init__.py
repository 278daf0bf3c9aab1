"""The synthetic world: part-labelled objects, a parametric hand, a PyBullet camera, HOI4D-layout clips.

- :mod:`pipeline.sim.catalog`: the data tables in ``pipeline/sim/tables`` (categories, parts, HOI4D ids, palette).
- :mod:`pipeline.sim.objects`: procedural objects; ``build_object(name, rng).spawn(client, pose)``.
- :mod:`pipeline.sim.hand_model`: the 21-joint hand and its named grasp types (no simulator needed).
- :mod:`pipeline.sim.hand_rig`: the hand as PyBullet capsules, for rendering and contact queries.
- :mod:`pipeline.sim.render`: ``Camera`` (Intrinsics + T_world_cam, OpenCV frame) and ``render``.
- :mod:`pipeline.sim.clips`: synthetic clips written in the real HOI4D layout, with a ground-truth sidecar;
  :mod:`pipeline.cli.synth` is its verb ``membank synth hoi4d``; :mod:`pipeline.sim.sheet` the contact sheet.

Nothing here is imported by ``membank``; importing this package does not import PyBullet.
"""
