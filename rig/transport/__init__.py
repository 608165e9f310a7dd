"""Links to the nodes: one module per kind of link (serial now; CAN with the CAN mapping)."""
