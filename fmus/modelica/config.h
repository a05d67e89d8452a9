/* An FMU generated from a model of the Modelica package NsomoCosim.mo: CasADi's C code of the model's explicit
 * right-hand side and outputs (model_gen.c, written by nsomo_cosim.modelica at build time) behind the shared FMI
 * glue. The map from FMU variables to the CasADi arguments is generated into model_map.h. */
#ifndef NSOMO_MODELICA_CONFIG_H
#define NSOMO_MODELICA_CONFIG_H

#include "model_map.h" /* generated: MODEL_NAME, NX, NU, NY, NP, MO_RHS, work sizes, value-reference tables */

#endif
