"""The ``mocapd`` sub-commands, one module each: ``HELP``, ``configure(parser)``, ``main(args)``."""
