"""The paper's experiment and what it is made of: orchestration (``run``: demonstration ->
training -> generalisation -> execution over ROS 2 processes; ``config``, ``observer``,
``analysis``), ``training`` (a bag -> the skill), ``demonstration`` (the built-in tutor),
``goals`` (goal files), ``supervisor`` (child processes) and ``plots`` (figures)."""
