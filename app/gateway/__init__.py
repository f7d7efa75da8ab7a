"""The gateway contract (design.md): what a cell's PLC gateway calls."""
