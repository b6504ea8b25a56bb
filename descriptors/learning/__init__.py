"""The learning core shared by the learned descriptors (``triplet_cnn``, ``diffusionnet``).

A learned descriptor brings its network, its inputs and its loss; this package brings
everything else of a fit, written once:

- :mod:`.loop`: the training loop. A budget by steps (or epochs) and minutes, whichever
  ends first; a validation every ``eval_every`` steps (and at every epoch end) that keeps
  the best weights by the descriptor's criterion; the history rows (the curves of the
  report); a tqdm bar whose total is the step the run will really stop at; wall, CPU and
  CUDA-event times; the cosine learning-rate decay over the budget.
- :mod:`.state`: the training state saved at every validation, so that a killed fit
  resumes where it stopped (the disk cache, keyed by the data and the parameters).
- :mod:`.device`: the device, bf16 autocast and the one-time kernel probe that decides it.
- :mod:`.model_file`: a fitted model as one ``.safetensors`` file (weights, arrays, JSON
  metadata; no pickle) and the weights digest that keys the descriptor cache.
- :mod:`.descriptor`: :class:`~.descriptor.LearnedDescriptor`, the base class that gives
  a learned descriptor ``save``, ``load``, ``weights_hash`` and ``time_compute``.

Importing this package (or :mod:`.state`, :mod:`.descriptor`) does not import torch.
"""
