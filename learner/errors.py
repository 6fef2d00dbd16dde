"""Errors of the learner.

LearnerError
├── WeightsError        a weight file or manifest that must not be loaded (hash, format)
│   └── OutdatedWeightsError   written in an older weight format of this project: retrain
└── DatasetError        episodes that cannot be read or split as asked
"""


class LearnerError(Exception):
    pass


class WeightsError(LearnerError):
    pass


class OutdatedWeightsError(WeightsError):
    pass


class DatasetError(LearnerError):
    pass
