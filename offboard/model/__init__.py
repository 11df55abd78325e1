"""The paper's quadcopter model on batched numpy arrays (the lowest floor: numpy only)."""
