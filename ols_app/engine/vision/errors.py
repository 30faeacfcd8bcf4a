"""Errors raised by the vision package."""

from ols_app.engine.errors import OlsError


class VisionError(OlsError, ValueError):
    """An image, box, homography or model handed to the vision code is unusable.

    The message names the parameter and what was expected.
    """
