"""The ``rtlib`` console script (:mod:`clients.cli.app`), one module per command group."""
