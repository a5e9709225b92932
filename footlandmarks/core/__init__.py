"""footlandmarks core: numpy + scipy only, never bpy.

Public API: ``predict_landmarks``, ``Options``, ``Result`` and the error family.
"""
from .api import METHODS, Result, predict_landmarks
from .errors import FileFormatError, FootLandmarksError, InputError, LandmarkError, RegistrationError
from .options import Options

__all__ = ["predict_landmarks", "Options", "Result", "METHODS", "FootLandmarksError", "InputError",
           "LandmarkError", "FileFormatError", "RegistrationError"]
