"""The paper's penalty-gradient solver (section 3.3): costate recursion, information gradients, the step rules."""
