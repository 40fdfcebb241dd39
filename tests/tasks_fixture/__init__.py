"""Tasks that live outside the library, as a user's would: one folder each, registered by the
code that uses them (``register_task``, plus ``register_task_config`` for the recipe's
``task=<name>``). They prove that adding a task touches nothing else."""
