"""Pure, clock-free control laws: observers, tracking differentiator, cascade ADRC, LQR."""
