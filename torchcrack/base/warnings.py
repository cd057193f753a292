"""The package's one warning class."""


class TorchcrackWarning(UserWarning):
    """A setting was adjusted or a result needs the user's attention."""
