"""One module per ``ttpipe`` sub-command.

Each module defines ``add_arguments(parser)`` and ``run(args) -> int`` (the exit code) and
keeps heavy imports inside ``run`` so that ``ttpipe --help`` stays fast.
"""
