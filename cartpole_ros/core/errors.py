"""Errors a user can cause (bad file, bad argument, corrupt bag).

The ``cartpole`` CLI prints them as one line naming the culprit and exits 2;
nothing else should print a traceback for bad input.
"""


class CartpoleError(Exception):
    """Bad user input: the message names the file/key/value that is wrong."""
