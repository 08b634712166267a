"""Registrars that return results which got around RegistrationResult's and RigidTransform's validation.

Each returns a "converged" result; the pipeline must re-check it and blame the
plugin.  ``object.__setattr__`` writes through the frozen attrs classes and
``object.__new__`` skips their constructors, as buggy plugin code might.
"""

import numpy as np

import regpipe
from regpipe import RegistrationResult, RigidTransform
from regpipe.result import IterationRecord


def _converged(transform, history=()):
    return RegistrationResult(transform, True, 1, 1.0, 0.0, "relative-change", history)


def _with_matrix(matrix):
    transform = RigidTransform.identity()
    object.__setattr__(transform, "matrix", np.asarray(matrix, dtype=np.float64))
    return transform


class _Registrar:
    uses_index = False

    def register(self, source, target, initial, index):
        return self.result()


class Scaled(_Registrar):
    """A transform that doubles every distance."""

    def result(self):
        return _converged(_with_matrix(np.diag([2.0, 2.0, 2.0, 1.0])))


class NanTransform(_Registrar):
    """A transform with a NaN translation."""

    def result(self):
        matrix = np.eye(4)
        matrix[0, 3] = np.nan
        return _converged(_with_matrix(matrix))


class Hollow(_Registrar):
    """A RigidTransform made with object.__new__: it has no matrix at all."""

    def result(self):
        return _converged(object.__new__(RigidTransform))


class BadFitness(_Registrar):
    """A fitness of 1.5, written after the result was validated."""

    def result(self):
        result = _converged(RigidTransform.identity())
        object.__setattr__(result, "fitness", 1.5)
        return result


class NegativeRmse(_Registrar):
    """An rmse of -1, written after the result was validated."""

    def result(self):
        result = _converged(RigidTransform.identity())
        object.__setattr__(result, "inlier_rmse", -1.0)
        return result


class BadHistory(_Registrar):
    """A valid final estimate, but a sheared transform in the history."""

    def result(self):
        record = IterationRecord(0, 0.0, 0.0, 1.0, 10, RigidTransform.identity())
        shear = np.eye(4)
        shear[0, 1] = 0.5
        object.__setattr__(record, "transform", _with_matrix(shear))
        return _converged(RigidTransform.identity(), (record,))


class Honest(_Registrar):
    """Returns the identity, validly: the control case."""

    def result(self):
        record = IterationRecord(0, 0.0, 0.0, 1.0, 10, RigidTransform.identity())
        return _converged(RigidTransform.identity(), (record,))


REGISTRARS = {
    "hostile-scaled": Scaled, "hostile-nan": NanTransform, "hostile-hollow": Hollow,
    "hostile-fitness": BadFitness, "hostile-rmse": NegativeRmse, "hostile-history": BadHistory,
    "hostile-honest": Honest,
}


@regpipe.hookimpl
def regpipe_components():
    return [regpipe.Component("registrar", name, cls) for name, cls in REGISTRARS.items()]
