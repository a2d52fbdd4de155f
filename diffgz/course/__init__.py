"""The course's own code, kept apart from the renderer's core: the Gz API (``gz``, a thin
layer over the pipeline), Application4 replayed through it (``application4``, run as
``python -m diffgz.course.application4``) and Application4's scene constants and flat
colours (``app4``)."""
