"""The one exception type that means "the user asked for something invalid"."""


class UsageError(ValueError):
    """Bad input from a user: an unknown env id, a malformed perturbation, a budget <= 0, ...

    The message is one line that names what is wrong and, where it helps, what would be valid.
    The CLI prints it without a traceback and exits with code 2.
    """
