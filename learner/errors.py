"""Errors of the learner.

    LearnerError
    ├── WeightsError        a weight file or manifest that must not be loaded (hash, format)
    └── DatasetError        episodes that cannot be read or split as asked
"""


class LearnerError(Exception):
    pass


class WeightsError(LearnerError):
    pass


class DatasetError(LearnerError):
    pass
