"""HilError: the root of every exception the bench raises on purpose (icd, devices, harness), so
that a user's script catches one type. It lives here because icd is the package every side
imports (the FSW processes too)."""


class HilError(Exception):
    """Something the bench was asked to do cannot be done: bad input, a link that will not open."""
