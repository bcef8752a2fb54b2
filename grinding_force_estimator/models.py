"""Transitional: the names this module had, now in runtime, forward, network, model_file and
filters (removed once every caller imports the new modules)."""

from grinding_force_estimator.filters import LowPassFilter  # noqa: F401
from grinding_force_estimator.forward import (Normalisation, count_parameters,  # noqa: F401
                                              default_arch)
from grinding_force_estimator.model_file import (FORMAT, FORMAT_VERSION, load_model,  # noqa
                                                 save_model, shipped_model_path)
from grinding_force_estimator.network import build_estimator, build_network  # noqa: F401
from grinding_force_estimator.runtime import (KINDS, NETWORK_KINDS, STATEFUL_KINDS,  # noqa
                                              Estimator, EstimatorStream, feature_config_for,
                                              make_fused)
