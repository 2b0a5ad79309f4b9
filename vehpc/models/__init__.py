"""Vehicle models."""

from .._model import AbstractModel as AbstractModel
from ._bicycle import Bicycle as Bicycle, magic_formula as magic_formula
from ._full_car import FullCar as FullCar
from ._half_car import HalfCar as HalfCar
from ._iso8608 import ISO8608Road as ISO8608Road
from ._quarter_car import (
    AbstractRoad as AbstractRoad,
    QuarterCar as QuarterCar,
    SineRoad as SineRoad,
    StepRoad as StepRoad,
)
from ._roll_yaw import (
    AbstractSteering as AbstractSteering,
    ConstantSteer as ConstantSteer,
    LaneChange as LaneChange,
    RollYawVehicle as RollYawVehicle,
)
