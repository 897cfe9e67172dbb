"""Training for annfw's networks.

* :mod:`.mlp` -- the one-hidden-layer perceptron (tanh or linear hidden, linear output),
  its parameter vector and analytic Jacobian;
* :mod:`.bp` -- the paper's backpropagation (001 Algorithm 1, eq. (17)-(19));
* :mod:`.lm` -- Levenberg-Marquardt with adaptive damping;
* :mod:`.noe` -- output-error (free-run) training by LM with recurrent sensitivities;
* :mod:`.linear` -- least-squares ARX and the 2nd-order transfer-function estimate;
* :mod:`.grid` -- the Table 2 grid of 001;
* :mod:`.identifier`, :mod:`.controller`, :mod:`.gantry_id` -- the shipped models;
* :mod:`.model_io` -- writing ``annfw-mlp/1`` model files.
"""
