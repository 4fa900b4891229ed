"""The model and its closed-form solution: `model`, `protocol`, `fastmath`, `exact`, `mpref`,
`shells`, `hard_places`."""
