"""The ``cartpole`` command line: ``main`` parses, ``commands/`` holds one module per subcommand,
each imported only when its subcommand runs."""
