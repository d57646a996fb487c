"""sldseg's user-facing layer: the command line and the viser server over `core`."""
