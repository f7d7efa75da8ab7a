"""The ``multical`` command line interface."""
