"""The array types of the annotations (jaxtyping), one name for each meaning."""

from jaxtyping import Array, ArrayLike, Float

Scalar = Float[Array, ""]  # one value: a 0-d array
Batched = Float[Array, "*batch"]  # a value or a batch of them, taken elementwise
# what a function takes: also Python and numpy numbers (it returns Scalar arrays)
ScalarLike = Float[ArrayLike, ""]
