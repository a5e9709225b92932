"""footlandmarks core: numpy + scipy only, never bpy.

Public API: ``predict_landmarks``, ``predict_feet`` (every foot of a scan), ``Options``,
``Result`` and the error family.
"""
from .api import METHODS, Result, predict_feet, predict_landmarks
from .errors import FileFormatError, FootLandmarksError, InputError, LandmarkError, RegistrationError
from .options import Options

__all__ = ["predict_landmarks", "predict_feet", "Options", "Result", "METHODS", "FootLandmarksError",
           "InputError", "LandmarkError", "FileFormatError", "RegistrationError"]
