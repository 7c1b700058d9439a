"""The floor as a thin plate: the ACM element, the mesh, the model, and its influence fields."""

from floorloc.plate.influence import InfluenceField, influence_field
from floorloc.plate.model import PlateModel

__all__ = ["InfluenceField", "PlateModel", "influence_field"]
