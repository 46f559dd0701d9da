"""afmgen: symbolic AFM model and near-optimal controllers turned into verified, embeddable C."""

__version__ = "0.1.0"
