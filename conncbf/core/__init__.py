"""The maths layer: graph (λ2 and its gradient), CBF rows, the QP, the safety filter, tasks and
the simulator. NumPy, SciPy and Clarabel only: nothing here touches files, Hydra or Polars."""
