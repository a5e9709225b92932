"""The one exception family users see.

Every problem with the user's input raises a subclass of ``FootLandmarksError``
(itself a ``ValueError``), with a message that says what is wrong and what to
do, so the Blender side, the batch runner and scripts can catch one type.
"""


class FootLandmarksError(ValueError):
    """Base class of every error footlandmarks raises on bad input."""


class InputError(FootLandmarksError):
    """An input array or mesh is unusable (empty, NaN, degenerate, bad faces)."""


class SeveralPartsError(InputError):
    """The scan falls into separate parts of a foot's size (two feet, say)."""


class LandmarkError(FootLandmarksError):
    """Landmarks are missing, duplicated or malformed."""


class FileFormatError(FootLandmarksError):
    """A mesh or landmark file cannot be read."""


class RegistrationError(FootLandmarksError):
    """The registration could not produce a usable answer."""
