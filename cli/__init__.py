"""The ``muqi`` command line (click): one module per command group, ``main.py`` the entry."""
