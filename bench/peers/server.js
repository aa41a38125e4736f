// The peer of bench/peers.py: @neo4j/graphql 7 behind Apollo Server 4, over the Neo4j graph
// that ipalm stores (docs/store.md "The graph in each backend", ipalm/graph/neo4j/rows.py).
// Env: NEO4J_URI (bolt URI, no auth), NEO4J_USER / NEO4J_PASSWORD (optional),
// NEO4J_DATABASE (optional, default the server's), PEER_PORT (the port to listen on, 127.0.0.1). Prints "listening <url>" once ready.
import { ApolloServer } from "@apollo/server";
import { startStandaloneServer } from "@apollo/server/standalone";
import { Neo4jGraphQL } from "@neo4j/graphql";
import neo4j from "neo4j-driver";

// ipalm's labels, relationship types and property names (snake_case in the graph, mapped to
// the camelCase field names of ipalm's own schema with @alias).
const typeDefs = /* GraphQL */ `
  type File @node {
    sha256: String!
    size: Int
    mediaType: String @alias(property: "media_type")
  }

  type Category @node {
    name: String!
    parents: [Category!]! @relationship(type: "IS_A", direction: OUT)
  }

  type Material @node {
    name: String!
  }

  union Label = Category | Material

  type P @relationshipProperties {
    p: Float!
    position: Int
  }

  type ObjectInstance @node {
    id: ID!
    dataset: String
    datasetId: String @alias(property: "dataset_id")
    maker: String
    commonName: String @alias(property: "common_name")
    created: String
    category: [Category!]! @relationship(type: "INSTANCE_OF", direction: OUT)
    file: [File!]! @relationship(type: "STORED_IN", direction: OUT)
  }

  type SetupElement @node {
    id: ID!
    type: String!
    name: String!
    parameters: String
    outputQuantities: [String!] @alias(property: "output_quantities")
  }

  type Setup @node {
    id: ID!
    key: String
    elements: [SetupElement!]! @relationship(type: "HAS", direction: OUT)
  }

  type Property @node {
    name: String!
  }

  type EstimateElement @node {
    position: Int
    name: String!
    mean: Float!
    std: Float
    unit: String!
    inputUnit: String @alias(property: "input_unit")
    file: [File!]! @relationship(type: "STORED_IN", direction: OUT)
  }

  type Estimate @node {
    id: ID!
    position: Int
    kind: String!
    method: String
    groundTruth: Boolean @alias(property: "ground_truth")
    property: [Property!]! @relationship(type: "OF_PROPERTY", direction: OUT)
    elements: [EstimateElement!]! @relationship(type: "HAS_ELEMENT", direction: OUT)
    labels: [Label!]! @relationship(type: "P", direction: OUT, properties: "P")
  }

  type SensorOutput @node {
    id: ID!
    position: Int
    quantity: String!
    unit: String
    values: [Float!]
    length: Int @cypher(statement: "RETURN size(this.values) AS n", columnName: "n")
    sensor: [SetupElement!]! @relationship(type: "FROM", direction: OUT)
    file: [File!]! @relationship(type: "STORED_IN", direction: OUT)
  }

  type Measurement @node {
    id: ID!
    uploadId: String! @alias(property: "upload_id")
    created: String!
    method: String
    groundTruth: Boolean @alias(property: "ground_truth")
    objectPoseTranslation: [Float!] @alias(property: "object_pose_translation")
    objectPoseRotation: [Float!] @alias(property: "object_pose_rotation")
    gripperPoseTranslation: [Float!] @alias(property: "gripper_pose_translation")
    gripperPoseRotation: [Float!] @alias(property: "gripper_pose_rotation")
    objectInstance: [ObjectInstance!]! @relationship(type: "OF", direction: OUT)
    setup: [Setup!]! @relationship(type: "ON", direction: OUT)
    estimates: [Estimate!]! @relationship(type: "PRODUCED", direction: OUT)
    sensorOutputs: [SensorOutput!]! @relationship(type: "HAS_OUTPUT", direction: OUT)
    image: [File!]! @relationship(type: "IMAGE", direction: OUT)
  }
`;

const uri = process.env.NEO4J_URI;
const port = Number(process.env.PEER_PORT);
if (!uri || !port) {
  console.error("NEO4J_URI and PEER_PORT must be set");
  process.exit(2);
}
const auth = process.env.NEO4J_USER
  ? neo4j.auth.basic(process.env.NEO4J_USER, process.env.NEO4J_PASSWORD ?? "")
  : undefined;
const driver = neo4j.driver(uri, auth);
await driver.verifyConnectivity();

const neoSchema = new Neo4jGraphQL({ typeDefs, driver });
const server = new ApolloServer({ schema: await neoSchema.getSchema() });
const database = process.env.NEO4J_DATABASE || undefined;
const { url } = await startStandaloneServer(server, {
  listen: { host: "127.0.0.1", port },
  context: async () => ({ sessionConfig: { database } }),
});
console.log(`listening ${url}`);

const stop = async () => {
  await server.stop();
  await driver.close();
  process.exit(0);
};
process.on("SIGTERM", stop);
process.on("SIGINT", stop);
