"""What is measured on the map: `mixing`, `volume`, `band`, `conventions` (mixing);
`dynamics`, `ftle`, `stability`, `periodic_orbits`, `continuation`, `manifolds` (dynamics
on the shells); `islands` (regular islands per orbit); `compare` (exact against
integrated)."""
