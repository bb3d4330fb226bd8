"""Fuzz campaign over the real nodes: every subscribed topic and every parameter.

Starts ``fake_baxter``, ``stiffness_estimator``, ``emg_publisher``, ``impedance_bridge``,
``dmp_planner`` (with a model built from :class:`~dmp_impedance.experiment.demonstration.CutDemonstration`)
and ``bag_recorder`` as processes on an isolated DDS domain (own ``ROS_DOMAIN_ID``, discovery
limited to localhost), starts the plan, and then, from an in-process rclpy node:

* publishes random, extreme and malformed messages on every topic a node subscribes (wrong
  sizes, NaN, +-inf, huge numbers, empty arrays, unknown / duplicate joint names, wrong image
  encodings / dimensions / data lengths, out-of-order and absurd stamps, type confusion);
* sets random, extreme and malformed values for every parameter of every node (discovered via
  ``list_parameters`` / ``describe_parameters``: wrong types, NaN, huge, negative, empty lists,
  wrong lengths, bad paths, a YAML file with a ``!!python/object`` tag) through the
  ``set_parameters`` services, and restores the value afterwards;
* starts nodes with bad start-up parameters (paths, types, values): each must exit with code 2
  and one ``error:`` line, without a traceback;

while a monitor checks every command of the ``impedance_bridge`` on
``/robot/limb/left/joint_command`` (TORQUE mode: 7 finite efforts within
``dmp_impedance.robot.baxter.EFFORT_LIMIT``) and the other nodes' outputs (finite joint states,
setpoints and stiffness within the mapping's bounds). Messages the fuzzer itself sends on shared
topics carry ``header.frame_id`` starting with ``fuzz``; the monitor judges every message that
does not (conservative: an untagged fuzz message would be judged too, never the reverse).

Afterwards: every node still alive, no traceback in any log, nodes with topic inputs logged
``rejected`` lines, the system recovers (correct stream info, robot re-enabled, plan restarted:
the bridge commands again), SIGINT shuts everything down with exit code 0, the bag is readable
and the ``!!python/object`` payload never ran.

Run: ``.venv/bin/python benchmarks/fuzz_campaign.py --seed 1 --duration 600 --out /tmp/fuzz``
(JSON summary in ``--out``). ``test/test_fuzz.py`` runs a short version of the same campaign.

Parts: ``values`` (value pools), ``messages`` (message builders, topics), ``params`` (parameter
cases), ``stats`` (counts, violations), ``setup`` (model, files, node arguments, bad start-ups),
``harness`` (the campaign), ``report`` (Markdown tables). Run it with
``benchmarks/fuzz_campaign.py``; ``test/test_fuzz.py`` runs a short version.
"""
