"""The closed loop without middleware.

(a) ``run_continuous``: the continuous-time closed loop (scipy solve_ivp, tight tolerances).
(b) ``run_discrete``: the same laws sampled every dt with zero-order hold: exactly the
    sequence of computations the ROS graph performs in lockstep (same functions, same order).
"""
