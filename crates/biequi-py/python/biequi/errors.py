"""Exceptions raised by biequi. Every one derives from :class:`BiequiError`; each also derives from the
built-in exception a caller would expect (``ValueError`` for bad input, ``RuntimeError`` for a failed
registration), so ``except ValueError`` works too."""

from __future__ import annotations

__all__ = ["BiequiError", "InputError", "InputTypeError", "WeightsError", "PointCloudFileError", "RegistrationError"]


class BiequiError(Exception):
    """Base class of every biequi error."""


class InputError(BiequiError, ValueError):
    """A point cloud or option is unusable: wrong shape or dtype, NaN/inf, empty, degenerate
    (all points identical or collinear), too few points, or an out-of-range option."""


class InputTypeError(InputError, TypeError):
    """An input is not an array of real numbers at all (a string, ``None``, a dict, a bool or complex
    array, ...). Also a :class:`TypeError`, as Python raises for a wrong type."""


class WeightsError(BiequiError, ValueError):
    """A weight file is not a valid biequi model (bad safetensors, wrong format_version or
    architecture, missing/misshapen/unused tensors), or no embedded model exists."""


class PointCloudFileError(BiequiError, ValueError):
    """A point-cloud file is malformed, truncated or of an unsupported variant. The message names the
    file and the problem."""


class RegistrationError(BiequiError, RuntimeError):
    """The registration ran but could not estimate a transform (too few correspondences)."""
