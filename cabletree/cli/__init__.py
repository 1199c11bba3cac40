"""The ``cabletree`` command line: one module per command group.

:mod:`~cabletree.cli.main` builds the parser and runs a command; :mod:`~cabletree.cli.run`
(``run``, ``check``, ``show``, ``list``), :mod:`~cabletree.cli.model` (``collect``, ``fit``),
:mod:`~cabletree.cli.hardware` (``hardware check | unlock | reboot``),
:mod:`~cabletree.cli.calibrate` (``calibrate gripper | tactile | landmark``),
:mod:`~cabletree.cli.hil` (``hil``) and :mod:`~cabletree.cli.cables` (``cables``) each add
their commands.
"""

from cabletree.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
