// openapi/openapi.yaml is a valid OpenAPI 3 document: schema, references, operation ids and parameters.
import SwaggerParser from "@apidevtools/swagger-parser";
import { fileURLToPath } from "node:url";
import path from "node:path";

const here = path.dirname(fileURLToPath(import.meta.url));
const file = path.join(here, "..", "..", "openapi", "openapi.yaml");
try {
  const api = await SwaggerParser.validate(file);
  const operations = Object.values(api.paths).flatMap(item =>
    ["get", "post", "put", "delete", "patch"].filter(m => item[m]));
  console.log(`openapi.yaml: valid OpenAPI ${api.openapi}, ${Object.keys(api.paths).length} paths, ` +
              `${operations.length} operations`);
} catch (e) {
  console.error(`openapi.yaml: INVALID: ${e.message}`);
  process.exit(1);
}
