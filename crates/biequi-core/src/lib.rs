//! BiEquiFormer inference engine (see docs/MODEL.md).
