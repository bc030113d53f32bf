"""The worlds stepped: C MuJoCo (`sim`), MJX with every world's own stair as a batched model
and its `in_axes` (`mjx_worlds`), and the tracks' surface velocity (`surfacevel`)."""
