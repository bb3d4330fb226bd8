"""Subcommands of the ``dmp-impedance`` CLI, one module each (see :mod:`dmp_impedance.cli`)."""
