"""Support for the tests and the benchmarks (one place, imported by both; no pytest here).

``ros_env`` (an isolated DDS domain per test or run), ``processes`` (the package's executables
as child processes with a log file), ``probe`` (an in-process rclpy node with its own context,
to watch topics and call services), ``faults`` (the fault tests' stack and monitor, shared with
``benchmarks/fault_campaign.py``), ``fuzz`` (the fuzz campaign, in parts). The pytest fixtures
that use them are in ``test/conftest.py``. It ships with the package (as ``numpy.testing`` does),
so ``benchmarks/`` and ``test/`` import it by name, never through ``sys.path``.
"""
