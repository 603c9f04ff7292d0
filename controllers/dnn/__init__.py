"""Neural-network imitation of a local NMPC (paper, section 4).

- ``features``: the argument z = (r_s, x_s, v_in_s, d_s) and target u_s as named vectors;
- ``dataset``: sharded, resumable, parallel data sets with a manifest;
- ``train``: NN-L-H networks (sigmoid, standardised, full-batch RPROP);
- ``model``: the model file and its numpy inference.
"""

from cryo_gym.controllers.dnn.features import FeatureSpec
from cryo_gym.controllers.dnn.model import DNNModel

__all__ = ["DNNModel", "FeatureSpec"]
