"""memslam's device and circuit layer: HP memristors, MLIF neurons, SPICE co-simulation.

Knows nothing of SLAM. Public API: the device names of ``hwsim.__all__``::

    from hwsim import MemristorParams, NeuronParams, MLIFPopulation, simulate_neuron
    from hwsim import NeuronMismatch, cell_parameters, CellParameters   # per-cell neuron mismatch
    from hwsim import Crossbar, CrossbarConfig, energy_report, load_profile

and these modules, each public by its own ``__all__``::

    from hwsim import spice         # the same neuron in ngspice
    from hwsim import tile          # crossbar tiles: ngspice decks, the behavioural twin, spike trains
    from hwsim import validate      # SPICE against behavioural: the equivalence cases and their stimuli
    from hwsim import rtl           # cycle-accurate models of rtl_models/ (RouterModel, ...)
    from hwsim import rtl_tools     # Icarus Verilog and Yosys runners for rtl_models/
    from hwsim import kernels       # the compiled integrators and crossbar kernels (numba)
    from hwsim import fmu           # the neuron as an FMI unit (population_factory, FMU_METHODS)
    from hwsim import cosim         # a co-simulation master stepping tile FMUs (run_cosim)
    from hwsim import report        # a run's energy under several profiles, as tables and plots
    from hwsim import sanafe_check  # the digital-loihi-sanafe profile against SANA-FE itself
    from hwsim import support       # errors, checks, atomic output, guards, CLI helpers

Modules not named here (``hwsim.io``, ``hwsim.guard``, ``hwsim.neuron``, ...) are the
implementation behind these names; other packages import from ``hwsim``, ``hwsim.support``
or the modules above, not from them.
"""

from .crossbar import (Crossbar, CrossbarConfig, gaussian_kernel_3d, wraparound_weight_matrix,
                       wraparound_weight_matrix_reference)
from .energy import (NetworkCounters, Profile, RunCounters, counters_from_dict, energy_report, load_counters,
                     load_profile, network_counters, save_counters, unseen_fraction)
from .errors import MemslamError, ParameterError, SpiceError, StimulusError
from .mismatch import CellParameters, NeuronMismatch, cell_parameters
from .neuron import MLIFPopulation, NeuronTrace, StepEnergy, simulate_neuron
from .params import MemristorParams, NeuronParams, load_params, save_params

__version__ = "0.1.0"

__all__ = [
    "MemristorParams",
    "NeuronParams",
    "MLIFPopulation",
    "NeuronMismatch",
    "CellParameters",
    "cell_parameters",
    "NeuronTrace",
    "StepEnergy",
    "simulate_neuron",
    "Crossbar",
    "CrossbarConfig",
    "gaussian_kernel_3d",
    "wraparound_weight_matrix",
    "wraparound_weight_matrix_reference",
    "energy_report",
    "load_profile",
    "Profile",
    "RunCounters",
    "NetworkCounters",
    "load_counters",
    "unseen_fraction",
    "counters_from_dict",
    "network_counters",
    "save_counters",
    "load_params",
    "save_params",
    "MemslamError",
    "ParameterError",
    "SpiceError",
    "StimulusError",
    "__version__",
]
