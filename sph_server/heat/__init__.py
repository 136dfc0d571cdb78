"""Heat: conduction, the enthalpy–temperature relation, melting/evaporation, ejection of
vapour particles, and the laser's heat sources."""
