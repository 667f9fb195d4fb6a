"""The ``hoicap`` command line."""
