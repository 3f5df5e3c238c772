"""The algorithms' shared parts: networks, replay, prioritised replay, n-step returns and the functional
update (one graph, compiled or eager)."""
